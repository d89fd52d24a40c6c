// The live 3-D view: shapes from the view server's WebSocket (view/server.py) drawn with three.js.
// Frame: host/SOCKET_API.md (points 1..20 column by column, 4 per column, mm, relative to point 11; z up).
import * as THREE from 'three';
import { OrbitControls } from '/static/vendor/OrbitControls.js';
import { CSS2DRenderer, CSS2DObject } from '/static/vendor/CSS2DRenderer.js';
import { ShapeClient } from '/static/shapesense-client.js';

const GRID = await (await fetch('/grid')).json();  // the points' numbering, from host/point_grid.py
const COLUMNS = GRID.columns, ROWS = GRID.rows;
const Z_RANGE_MM = 3;  // colour: z from -3 mm (blue) through 0 (white) to +3 mm (red)
const HEALTH_OK = 'ok';

// ---------------------------------------------------------------- state the page shows (and tests read)
const view = window.shapesenseView = {
  loadId: Math.random().toString(36).slice(2),  // changes only when the page is reloaded
  received: 0, applied: 0, rendered: 0, lineDrops: 0, clientDrops: 0, viewDrops: 0,
  daemon: 'connecting', socketOpen: false, info: null, last: null, paused: false, recording: null,
  lastRecording: null, arrivals: [],
};

// ---------------------------------------------------------------- scene
const container = document.getElementById('scene');
const renderer = new THREE.WebGLRenderer({ antialias: false });
renderer.setPixelRatio(window.devicePixelRatio);
container.appendChild(renderer.domElement);
const labels = new CSS2DRenderer();
labels.domElement.style.position = 'absolute';
labels.domElement.style.top = '0';
labels.domElement.style.pointerEvents = 'none';
container.appendChild(labels.domElement);

const scene = new THREE.Scene();
scene.background = new THREE.Color(0x101418);
const camera = new THREE.PerspectiveCamera(40, 1, 1, 2000);
camera.up.set(0, 0, 1);
camera.position.set(-20, -110, 80);
const controls = new OrbitControls(camera, renderer.domElement);
controls.target.set(0, 0, 0);
controls.addEventListener('change', () => { dirty = true; });

scene.add(new THREE.AmbientLight(0xffffff, 0.9));
const sun = new THREE.DirectionalLight(0xffffff, 2.0);
sun.position.set(40, -60, 120);
scene.add(sun);

// the surface: 20 vertices, two triangles per grid cell
const positions = new Float32Array(COLUMNS * ROWS * 3);
const colours = new Float32Array(COLUMNS * ROWS * 3);
const index = [];
for (let c = 0; c < COLUMNS - 1; c++) {
  for (let r = 0; r < ROWS - 1; r++) {
    const a = c * ROWS + r, b = (c + 1) * ROWS + r;
    index.push(a, b, b + 1, a, b + 1, a + 1);
  }
}
const geometry = new THREE.BufferGeometry();
geometry.setAttribute('position', new THREE.BufferAttribute(positions, 3));
geometry.setAttribute('color', new THREE.BufferAttribute(colours, 3));
geometry.setIndex(index);
const surface = new THREE.Mesh(geometry, new THREE.MeshStandardMaterial({
  vertexColors: true, side: THREE.DoubleSide, roughness: 0.6, metalness: 0.0,
}));
scene.add(surface);
const dots = new THREE.Points(geometry, new THREE.PointsMaterial({ color: 0x202020, size: 2.2 }));
scene.add(dots);

const pointLabels = [];
for (let i = 0; i < COLUMNS * ROWS; i++) {
  const div = document.createElement('div');
  div.className = 'label';
  div.textContent = String(i + 1);
  const label = new CSS2DObject(div);
  scene.add(label);
  pointLabels.push(label);
}

// axes in mm through point 11; a 10 mm grid, with its tick labels, as a floor below the patch
const FLOOR_MM = -20;
const GRID_SIZE_MM = 80, GRID_DIVISIONS = 8;  // the floor grid: 10 mm squares
scene.add(new THREE.AxesHelper(45));
const grid = new THREE.GridHelper(GRID_SIZE_MM, GRID_DIVISIONS, 0x3a4652, 0x26303a);
grid.rotation.x = Math.PI / 2;
grid.position.z = FLOOR_MM;
scene.add(grid);
function axisLabel(text, x, y, z, cls = 'axis') {
  const div = document.createElement('div');
  div.className = cls;
  div.textContent = text;
  const label = new CSS2DObject(div);
  label.position.set(x, y, z);
  scene.add(label);
  return div;
}
axisLabel('x (mm)', 50, 0, 0);
axisLabel('y (mm)', 0, 50, 0);
const zLabel = axisLabel('z (mm)', 0, 0, 50);
for (let t = -40; t <= 40; t += 20) {
  if (t === 0) continue;
  axisLabel(String(t), t, -44, FLOOR_MM);
  axisLabel(String(t), -44, t, FLOOR_MM);
}
axisLabel(`floor grid: ${GRID_SIZE_MM / GRID_DIVISIONS} mm, at z = ${FLOOR_MM} mm`, 0, -52, FLOOR_MM);

function zColour(z, out, k) {
  const t = Math.max(-1, Math.min(1, z / Z_RANGE_MM));  // blue - white - red
  out[k] = t < 0 ? 1 + t : 1;
  out[k + 1] = 1 - Math.abs(t);
  out[k + 2] = t > 0 ? 1 - t : 1;
}

let dirty = true;
let zScale = 1;  // the z exaggeration chosen in the panel (the z axis label says it)
function applyShape(points) {
  for (let i = 0; i < points.length; i++) {
    const [x, y, z] = points[i];
    positions[3 * i] = x; positions[3 * i + 1] = y; positions[3 * i + 2] = z * zScale;
    zColour(z, colours, 3 * i);
    pointLabels[i].position.set(x, y, z * zScale + 1.5);
  }
  geometry.attributes.position.needsUpdate = true;
  geometry.attributes.color.needsUpdate = true;
  geometry.computeVertexNormals();
  dirty = true;
  view.applied++;
}

function resize() {
  const w = container.clientWidth, h = container.clientHeight;
  renderer.setSize(w, h);
  labels.setSize(w, h);
  camera.aspect = w / Math.max(h, 1);
  camera.updateProjectionMatrix();
  dirty = true;
}
window.addEventListener('resize', resize);
resize();

const LABEL_PERIOD_MS = 66;
let labelsDrawn = 0, labelsDue = false;
function frame() {
  controls.update();
  if (dirty) {  // draw only when something changed: a still patch leaves the canvas as it is
    renderer.render(scene, camera);
    const now = performance.now();
    if (now - labelsDrawn > LABEL_PERIOD_MS) {  // the 33 labels are DOM layout: at most 15 times a second
      labels.render(scene, camera);
      labelsDrawn = now;
    } else {
      labelsDue = true;
    }
    view.rendered++;
    dirty = false;
  } else if (labelsDue && performance.now() - labelsDrawn > LABEL_PERIOD_MS) {
    labels.render(scene, camera);
    labelsDrawn = performance.now();
    labelsDue = false;
  }
  requestAnimationFrame(frame);
}
requestAnimationFrame(frame);

// ---------------------------------------------------------------- the panel
const $ = (id) => document.getElementById(id);
const gaugeRows = [];
for (let c = 0; c < 6; c++) {
  const row = document.createElement('div');
  row.className = 'gauge';
  row.innerHTML = `<span>${c}</span><div class="track"><div class="mid"></div><div class="bar"></div></div>` +
    '<span class="state">–</span>';
  $('gauges').appendChild(row);
  gaugeRows.push({ row, bar: row.querySelector('.bar'), state: row.querySelector('.state') });
}

function showGauges(shape) {
  const strain = shape.strain || [];
  const health = shape.health || [];
  const used = shape.inputs_used || [0, 1, 2, 3, 4, 5];
  for (let c = 0; c < 6; c++) {
    const g = gaugeRows[c];
    const s = Math.max(-1, Math.min(1, (strain[c] || 0) / 3));  // normalised strain, ±3 fills the bar
    g.bar.style.left = `${50 + Math.min(0, s) * 50}%`;
    g.bar.style.width = `${Math.abs(s) * 50}%`;
    const state = health[c] || HEALTH_OK;
    g.row.classList.toggle('bad', state !== HEALTH_OK);
    g.state.textContent = state + (used.includes(c) ? '' : ' (out)');
  }
}

function showFacts() {
  const now = performance.now();
  while (view.arrivals.length && now - view.arrivals[0] > 1000) view.arrivals.shift();
  const info = view.info;
  $('daemon').textContent = view.socketOpen ? view.daemon : 'view server unreachable';
  $('daemon').className = view.socketOpen && view.daemon === 'connected' ? '' : 'down';
  $('patch-id').textContent = info && info.patch ? (info.patch.patch_id || '(none)') : '–';
  $('firmware').textContent = info && info.patch ? `${info.patch.firmware} @ ${info.patch.rate_hz} Hz` : '–';
  $('model-id').textContent = info && info.model ? info.model.model_id : '–';
  $('rate').textContent = String(view.arrivals.length);
  $('latency').textContent = view.latencyMs === undefined ? '–' : `${view.latencyMs.toFixed(1)} ms`;
  $('drops').textContent = `${view.lineDrops} on the line, ${view.clientDrops + view.viewDrops} by the view`;
  const last = view.last;
  $('status').textContent = last ? `${last.status}${last.degraded ? ', DEGRADED' : ''}${view.paused ? ' (paused)' : ''}` : '–';
  if (last) showGauges(last);
}
setInterval(showFacts, 250);

$('zscale').addEventListener('change', () => {
  zScale = Number($('zscale').value);
  zLabel.textContent = zScale === 1 ? 'z (mm)' : `z (mm, drawn ×${zScale})`;
  if (view.last && view.last.points) applyShape(view.last.points);
});

$('pause').addEventListener('click', () => {
  view.paused = !view.paused;
  $('pause').textContent = view.paused ? 'Resume' : 'Pause';
  $('pause').classList.toggle('on', view.paused);
});

function csvOf(lines) {
  const head = ['seq', 'host_time', 'status'];
  for (let i = 1; i <= 20; i++) head.push(`x${i}`, `y${i}`, `z${i}`);
  for (let c = 0; c < 6; c++) head.push(`strain_raw${c}`);
  const rows = [head.join(',')];
  for (const text of lines) {
    const m = JSON.parse(text);
    const pts = m.points ? m.points.flat() : new Array(60).fill('');
    rows.push([m.seq, m.host_time, m.status, ...pts, ...m.strain_raw].join(','));
  }
  return rows.join('\n') + '\n';
}

$('record').addEventListener('click', () => {
  if (view.recording === null) {
    view.recording = [];
    $('record').textContent = 'Stop and save';
    $('record').classList.add('on');
    return;
  }
  const lines = view.recording, format = $('format').value;
  view.recording = null;
  $('record').textContent = 'Record';
  $('record').classList.remove('on');
  const body = format === 'csv' ? csvOf(lines) : lines.join('\n') + '\n';
  const blob = new Blob([body], { type: format === 'csv' ? 'text/csv' : 'application/x-ndjson' });
  const link = document.createElement('a');
  link.href = URL.createObjectURL(blob);
  link.download = `shapesense-${new Date().toISOString().replace(/[:.]/g, '-')}.${format}`;
  document.body.appendChild(link);
  link.click();
  link.remove();
  view.lastRecording = { format, shapes: lines.length, bytes: body.length, name: link.download };
  $('recording').textContent = `saved ${lines.length} shapes as ${link.download}`;
});

// ---------------------------------------------------------------- the stream
let lastSeq = null;
function onMessage(text) {
  const m = JSON.parse(text);
  switch (m.class) {
    case 'SHAPE': {
      view.received++;
      view.arrivals.push(performance.now());
      view.latencyMs = Date.now() - m.host_time * 1000;
      if (m.drops) view.clientDrops += m.drops;
      if (lastSeq !== null) view.lineDrops += (m.seq - lastSeq - 1 + 65536) % 65536;
      lastSeq = m.seq;
      view.last = m;
      if (view.recording !== null) view.recording.push(text);
      if (!view.paused && m.points) applyShape(m.points);
      break;
    }
    case 'INFO': view.info = m; break;
    case 'VIEW':
      view.daemon = m.daemon;
      if (m.dropped !== undefined) view.viewDrops = m.dropped;
      if (m.daemon !== 'connected') lastSeq = null;
      break;
    case 'DEVICE': if (m.event === 'connected' || m.event === 'disconnected') lastSeq = null; break;
    default: break;
  }
}

// the socket API's JavaScript client (shapesense-client.js) over the view server's WebSocket
const client = ShapeClient.webSocket(`ws://${location.host}/ws`);
view.client = client;  // for the page's tests: client.request(), client.poll()
client.on('message', (_message, text) => onMessage(text));
client.on('state', (open) => {  // the view server restarted or went away: the client reconnects, the page stays
  view.socketOpen = open;
  if (!open) lastSeq = null;
});
const RETRY_FIRST_MS = 250, RETRY_MAX_MS = 2000;  // the page's reconnects back off between these
let retryMs = RETRY_FIRST_MS;
function connect() {
  client.connect().then(() => { retryMs = RETRY_FIRST_MS; }, () => {
    setTimeout(connect, retryMs);
    retryMs = Math.min(2 * retryMs, RETRY_MAX_MS);
  });
}
connect();
