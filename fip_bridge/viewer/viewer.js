// The viewer's entry: one WebSocket to the server (protocol/SPEC.md: one msgpack map per
// binary frame), a 3D view and one panel per performer. It reconnects on its own.
import { View, PALETTE } from './scene.js';
import { PerformerPanel } from './panel.js';

const { encode, decode } = window.MessagePack;       // vendor/msgpack.min.js (UMD)
const PING_MS = 2000;
const LOG_LINES = 8;

const $ = (sel) => document.querySelector(sel);
const view = makeView($('#scene'));
$('#follow').onchange = (ev) => { view.follow = ev.target.checked; };
const panels = new Map();
const state = {
  ws: null, hello: null, nextId: 1, retryMs: 500, subscribeId: null, subscribed: false,
  convention: 'unity',     // of the server's messages now: hello's, then ours once acked
  pending: new Map(),      // command id -> {what, panel}
  stats: { messages: 0, frames: 0, dropped: 0, rttMs: null },
};
window.fipViewer = { state, view };   // for the browser test and for poking from the console

// Without WebGL the panels still work; the 3D view says why it is empty.
function makeView(container) {
  try {
    return new View(container);
  } catch (e) {
    container.textContent = `3D view unavailable (WebGL: ${e.message})`;
    container.classList.add('no-gl');
    return { follow: false, setPerformers() {}, clear() {}, setPose() {}, setSites() {} };
  }
}

function wsUrl() {
  const token = new URLSearchParams(location.search).get('token');
  const scheme = location.protocol === 'https:' ? 'wss' : 'ws';
  return `${scheme}://${location.host}/ws` + (token ? `?token=${encodeURIComponent(token)}` : '');
}

function setConn(s, text) {
  const c = $('#conn');
  c.dataset.state = s;
  c.textContent = text || s;
}

function log(text, kind = 'info') {
  const li = document.createElement('li');
  li.dataset.kind = kind;
  li.textContent = `${new Date().toLocaleTimeString()} ${text}`;
  const list = $('#log');
  list.prepend(li);
  while (list.children.length > LOG_LINES) list.lastChild.remove();
}

// Sends a command with a fresh id; returns the id so the caller can match the ack/error.
function send(msg, what, panel) {
  if (!state.ws || state.ws.readyState !== WebSocket.OPEN) {
    log(`not connected: ${what || msg.type} not sent`, 'error');
    return null;
  }
  const id = state.nextId++;
  state.pending.set(id, { what: what || msg.type, panel });
  state.ws.send(encode({ ...msg, id }));
  return id;
}

function connect() {
  setConn('connecting');
  const ws = new WebSocket(wsUrl());
  ws.binaryType = 'arraybuffer';
  state.ws = ws;
  ws.onopen = () => {
    state.retryMs = 500;
    setConn('open', 'connected');
    // "model" is three.js's right-handed Y-up frame; frames sent before this subscribe
    // takes effect are in the Unity convention, so they are skipped until its ack.
    state.subscribed = false;
    state.subscribeId = send({ type: 'subscribe', performers: null, convention: 'model', status: true },
      'subscribe');
  };
  ws.onmessage = (ev) => {
    if (!(ev.data instanceof ArrayBuffer)) { state.stats.dropped++; return; }
    let msg;
    try { msg = decode(new Uint8Array(ev.data)); } catch (e) { state.stats.dropped++; return; }
    if (!msg || typeof msg !== 'object' || typeof msg.type !== 'string') { state.stats.dropped++; return; }
    state.stats.messages++;
    try {
      (HANDLERS[msg.type] || unknown)(msg);
    } catch (e) {                                  // a malformed message: count, show, go on
      state.stats.dropped++;
      log(`dropped a bad ${msg.type} message: ${e.message}`, 'error');
    }
  };
  ws.onclose = (ev) => {
    if (state.ws !== ws) return;
    state.ws = null;
    for (const p of panels.values()) p.offline();
    const unknownSites = (state.hello ? state.hello.sites : []).map((site) => ({ site, state: 'unknown' }));
    for (const id of panels.keys()) view.setSites(id, unknownSites);
    const refused = ev.code === 1006 && !state.hello;
    setConn(refused ? 'refused' : 'closed',
      `disconnected (${ev.code}${ev.reason ? ': ' + ev.reason : ''}), retrying`);
    state.hello = null;
    setTimeout(connect, state.retryMs);
    state.retryMs = Math.min(state.retryMs * 2, 5000);
  };
}

// Rest offsets come in the convention in force when they were sent; the scene is "model".
// Unity mirrors X (SPEC: position (-x, y, z)).
// A performer without its own skeleton takes the hello's canonical one.
function inModelFrame(list) {
  const mirror = state.convention !== 'model';
  return list.map((p) => {
    const off = p.rest_offsets || state.hello.rest_offsets;
    return { ...p, rest_offsets: mirror ? off.map(([x, y, z]) => [-x, y, z]) : off };
  });
}

function setPerformers(list) {
  list = inModelFrame(list);
  const sites = state.hello ? state.hello.sites : [];
  const keep = new Set(list.map((p) => p.id));
  for (const [id, panel] of panels) if (!keep.has(id)) { panel.remove(); panels.delete(id); }
  list.forEach((p, slot) => {
    const panel = panels.get(p.id);
    if (panel) panel.setPerformer(p);
    else panels.set(p.id, new PerformerPanel($('#performers'), p, sites,
      PALETTE[slot % PALETTE.length], (msg, what) => send(msg, what, p.id)));
  });
  const empty = $('#performers .empty');
  if (empty) empty.hidden = list.length > 0;
  view.setPerformers(list, state.hello.parents);
}

function reply(msg, ok) {
  const p = state.pending.get(msg.id);
  if (p) state.pending.delete(msg.id);
  if (msg.id === state.subscribeId && ok) Object.assign(state, { subscribed: true, convention: 'model' });
  if (p && p.panel !== undefined && panels.has(p.panel)) panels.get(p.panel).reply(msg.id, ok, msg.message);
  const what = p ? p.what : (msg.request || 'request');
  if (ok) log(`${what}: ok`);
  else log(`${what}: ${msg.code}: ${msg.message}`, 'error');
}

function unknown() { state.stats.dropped++; }

const HANDLERS = {
  hello(msg) {
    state.hello = msg;
    state.convention = msg.convention === 'model' ? 'model' : 'unity';
    $('#server').textContent = `${msg.server || 'server'} · protocol ${msg.protocol} · ${fmtFps(msg.fps)}`;
    for (const p of panels.values()) p.remove();
    panels.clear();
    view.clear();
    setPerformers(msg.performers || []);
    log(`connected to ${msg.server || 'server'}`);
    if (msg.protocol !== 1) log(`server speaks protocol ${msg.protocol}, this viewer 1`, 'error');
  },
  performers(msg) { if (state.hello) setPerformers(msg.performers || []); },
  frame(msg) {
    if (!state.subscribed) return;
    state.stats.frames++;
    view.setPose(msg.performer, msg.rotations, msg.root_position);
    const panel = panels.get(msg.performer);
    if (panel) panel.frame(msg);
  },
  status(msg) {
    const p = panels.get(msg.performer);
    if (p) p.status(msg);
    view.setSites(msg.performer, msg.sites);
  },
  calibration(msg) {
    const p = panels.get(msg.performer);
    if (p) p.calibration(msg);
    log(`calibration #${msg.performer}: ${msg.state}${msg.message ? ' · ' + msg.message : ''}`,
      msg.state === 'failed' ? 'error' : 'info');
  },
  assign(msg) {
    const p = panels.get(msg.performer);
    if (p) p.assign(msg);
    log(`assign #${msg.performer}: ${msg.message}`, msg.state === 'failed' ? 'error' : 'info');
  },
  ack(msg) { reply(msg, true); },
  error(msg) { reply(msg, false); },
  pong(msg) {
    if (typeof msg.t_us === 'number') {
      state.stats.rttMs = performance.now() - msg.t_us / 1000;
      $('#rtt').textContent = `round trip ${state.stats.rttMs.toFixed(1)} ms`;
    }
  },
};

function fmtFps(x) { return typeof x === 'number' ? `${x.toFixed(0)} fps` : ''; }

// Pings without an id: the pong is the answer, no ack to track.
setInterval(() => {
  if (state.ws && state.ws.readyState === WebSocket.OPEN) {
    state.ws.send(encode({ type: 'ping', t_us: Math.round(performance.now() * 1000) }));
  }
}, PING_MS);

(function tick() {
  for (const p of panels.values()) p.tick();
  requestAnimationFrame(tick);
})();

connect();
