// A Node app on the ShapeSense socket API with the JavaScript client: the newest shape five times a second.
//   node host/examples/watch.mjs HOST:PORT [COUNT]      (the daemon run with --tcp PORT)
import { ShapeClient } from '../../view/static/shapesense-client.js';

const [host, port] = (process.argv[2] ?? '127.0.0.1:7700').split(':');
const count = Number(process.argv[3] ?? 0);
const client = ShapeClient.tcp(host, Number(port));
const version = await client.connect();
console.log(`daemon ${version.release}, api ${version.api}`);
await client.watch({ fields: ['seq', 'points', 'status'] });
let drawn = 0;
const timer = setInterval(() => {
  const shape = client.latest();
  if (!shape || !shape.points) return;
  const peak = Math.max(...shape.points.map((p) => Math.abs(p[2])));
  console.log(`seq ${shape.seq}: largest |z| ${peak.toFixed(2)} mm (${shape.status})`);
  if (count && ++drawn >= count) { clearInterval(timer); client.close(); }
}, 200);
