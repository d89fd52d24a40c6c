// The ShapeSense socket API (host/SOCKET_API.md) for JavaScript, no dependencies: Node over the daemon's TCP
// port, browsers over the live view's WebSocket (view/server.py forwards each line). The live view uses it.
//
//   const client = ShapeClient.tcp('127.0.0.1', 7700);            // Node
//   const client = ShapeClient.webSocket(`ws://${location.host}/ws`); // a browser, through `shapesense view`
//   await client.connect();
//   await client.watch({ fields: ['seq', 'points'] });
//   client.on('shape', (shape) => draw(shape.points));              // every shape, or at your own pace:
//   requestAnimationFrame(() => draw(client.latest().points));      // the newest, never a backlog
//   const info = await client.request({ class: 'INFO' });
//   const newest = await client.poll();

const MAX_EVENTS = 256;

function tcpTransport(host, port) {
  return async () => {
    const net = await import('node:net');  // Node only; a browser never gets here
    const sock = net.connect({ host, port });
    sock.setEncoding('utf8');
    await new Promise((resolve, reject) => {
      sock.once('connect', resolve);
      sock.once('error', reject);
    });
    let buffer = '';
    const transport = {
      send: (text) => sock.write(text + '\n'),
      close: () => sock.destroy(),
      onLine: () => {},
      onClose: () => {},
    };
    sock.on('data', (chunk) => {
      buffer += chunk;
      let end;
      while ((end = buffer.indexOf('\n')) >= 0) {
        const line = buffer.slice(0, end);
        buffer = buffer.slice(end + 1);
        if (line) transport.onLine(line);
      }
    });
    sock.on('error', () => {});
    sock.on('close', () => transport.onClose());
    return transport;
  };
}

function webSocketTransport(url) {
  return () => new Promise((resolve, reject) => {
    const ws = new WebSocket(url);
    const transport = {
      send: (text) => ws.send(text),
      close: () => ws.close(),
      onLine: () => {},
      onClose: () => {},
    };
    ws.onopen = () => resolve(transport);
    ws.onerror = () => reject(new Error(`cannot open ${url}`));
    ws.onmessage = (event) => transport.onLine(event.data);
    ws.onclose = () => transport.onClose();
  });
}

export class ShapeClient {
  // open: a function returning a promise of a transport ({send, close, onLine, onClose}).
  constructor(open, { reconnect = true } = {}) {
    this.open = open;
    this.reconnect = reconnect;
    this.version = null;
    this.connected = false;
    this.listeners = { shape: [], event: [], message: [], state: [] };
    this.newest = null;
    this.events = [];
    this.pending = new Map();  // request id -> {resolve, classes}
    this.nextId = 1;
    this.watching = null;  // the WATCH sent, sent again after a reconnect
    this.transport = null;
    this.closed = false;
    this.retryMs = 100;
  }

  static tcp(host, port, options) { return new ShapeClient(tcpTransport(host, port), options); }

  static webSocket(url, options) { return new ShapeClient(webSocketTransport(url), options); }

  // kind: 'shape' (each SHAPE), 'event' (DEVICE, MODEL, ... and replies nobody waits for), 'message' (every
  // line: (object, text)), 'state' (true on connect, false when the connection went away).
  on(kind, fn) { this.listeners[kind].push(fn); return this; }

  // Connects; resolves with the daemon's VERSION (through the view: the view's first message).
  connect() {
    return new Promise((resolve, reject) => {
      this.firstMessage = resolve;
      this.open().then((transport) => {
        this.transport = transport;
        this.connected = true;
        this.retryMs = 100;
        transport.onLine = (line) => this._line(line);
        transport.onClose = () => this._lost();
        this._emit('state', true);
        if (this.watching) this.transport.send(JSON.stringify(this.watching));
      }, (error) => {
        this.firstMessage = null;
        reject(new Error(`no ShapeSense daemon: ${error.message}`));
      });
    });
  }

  // Sends a request and resolves with its reply (or its ERROR), matched by `id` (one is added when missing).
  request(request) {
    if (!this.connected) return Promise.reject(new Error('not connected'));
    const id = request.id ?? `js${this.nextId++}`;
    return new Promise((resolve) => {
      this.pending.set(id, resolve);
      this.transport.send(JSON.stringify({ ...request, id }));
    });
  }

  // Starts watching (rate: shapes per second; fields: a compact SHAPE; patches: only these patch ids' shapes);
  // kept across reconnects.
  watch({ rate, fields, patches } = {}) {
    this.watching = {
      class: 'WATCH', enable: true, ...(rate ? { rate } : {}), ...(fields ? { fields } : {}), ...(patches ? { patches } : {}),
    };
    return this.request(this.watching);
  }

  // The newest SHAPE received (null before the first).
  latest() { return this.newest; }

  // The daemon's newest shape, on request.
  async poll(fields) {
    const reply = await this.request({ class: 'POLL', ...(fields ? { fields } : {}) });
    if (reply.class === 'ERROR') throw new Error(reply.message);
    return reply.shape;
  }

  // The events received since the last call (oldest first).
  takeEvents() { const taken = this.events; this.events = []; return taken; }

  close() {
    this.closed = true;
    if (this.transport) this.transport.close();
  }

  _line(text) {
    let message;
    try { message = JSON.parse(text); } catch { return; }
    this._emit('message', message, text);
    if (this.firstMessage) {
      if (message.class === 'VERSION') this.version = message;
      const resolve = this.firstMessage;
      this.firstMessage = null;
      resolve(message);
    }
    if (message.class === 'SHAPE') {
      this.newest = message;
      this._emit('shape', message);
      return;
    }
    if (message.id !== undefined && this.pending.has(message.id)) {
      const resolve = this.pending.get(message.id);
      this.pending.delete(message.id);
      resolve(message);
      return;
    }
    this.events.push(message);
    if (this.events.length > MAX_EVENTS) this.events.shift();
    this._emit('event', message);
  }

  _lost() {
    this.connected = false;
    this._emit('state', false);
    for (const resolve of this.pending.values()) {
      resolve({ class: 'ERROR', code: 'failed', message: 'the connection went away' });
    }
    this.pending.clear();
    if (this.closed || !this.reconnect) return;
    setTimeout(() => this.connect().catch(() => this._lost()), this.retryMs);
    this.retryMs = Math.min(2 * this.retryMs, 2000);
  }

  _emit(kind, ...args) { for (const fn of this.listeners[kind]) fn(...args); }
}
