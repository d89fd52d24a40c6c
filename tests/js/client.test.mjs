// The JavaScript client (view/static/shapesense-client.js) against a real daemon over TCP, with Node's own test
// runner; tests/host/test_js_client.py starts the daemon and runs this with SHAPESENSE_TCP=host:port.
import { test } from 'node:test';
import assert from 'node:assert/strict';
import { ShapeClient } from '../../view/static/shapesense-client.js';

const [host, port] = (process.env.SHAPESENSE_TCP ?? '').split(':');

async function connected() {
  const client = ShapeClient.tcp(host, Number(port), { reconnect: false });
  const version = await client.connect();
  return { client, version };
}

function until(predicate, timeoutMs = 5000) {
  return new Promise((resolve, reject) => {
    const started = Date.now();
    const check = () => {
      const value = predicate();
      if (value) resolve(value);
      else if (Date.now() - started > timeoutMs) reject(new Error('timed out'));
      else setTimeout(check, 10);
    };
    check();
  });
}

test('connects and gets the VERSION first', async () => {
  const { client, version } = await connected();
  assert.equal(version.class, 'VERSION');
  assert.ok(version.capabilities.includes('poll'));
  assert.equal(client.version, version);
  client.close();
});

test('a request gets its own reply, matched by id', async () => {
  const { client } = await connected();
  const [info, stats] = await Promise.all([client.request({ class: 'INFO' }), client.request({ class: 'STATS' })]);
  assert.equal(info.class, 'INFO');
  assert.equal(stats.class, 'STATS');
  const refused = await client.request({ class: 'NOPE' });
  assert.equal(refused.class, 'ERROR');
  assert.equal(refused.code, 'unknown_class');
  client.close();
});

test('watching: compact shapes as they come, the newest at any time, the device state first', async () => {
  const { client } = await connected();
  const seen = [];
  client.on('shape', (shape) => seen.push(shape));
  const reply = await client.watch({ fields: ['seq', 'points'] });
  assert.deepEqual(reply.fields, ['seq', 'points']);
  await until(() => seen.length >= 10);
  assert.ok(Object.keys(seen[0]).every((k) => ['class', 'points', 'seq', 'drops'].includes(k)));
  assert.equal(seen[0].points.length, 20);
  assert.equal(client.latest(), seen[seen.length - 1]);
  const state = client.takeEvents().find((m) => m.class === 'DEVICE' && m.event === 'state');
  assert.ok(state && state.connected === true);
  client.close();
});

test('POLL gives the daemon its newest shape without watching', async () => {
  const { client } = await connected();
  let first = null;
  while (first === null) first = await client.poll(['seq', 'host_time']);  // null until the stream began
  assert.equal(first.class, 'SHAPE');
  assert.deepEqual(Object.keys(first).sort(), ['class', 'host_time', 'seq']);
  client.close();
});
