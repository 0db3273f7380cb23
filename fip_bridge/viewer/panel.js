// One panel per performer: the six sites (state, rate, acceleration plot), frame rate and
// latency, the degraded flag, Calibrate / Yaw reset, and the editable body measurements.
// Panels only render what the server says; commands go out through the `send` callback.

const ACC_POINTS = 60;          // status is ~1 Hz: one minute of |acc| per site
const CALIB_TEXT = {
  none: 'not calibrated', countdown: 'get into pose', holding: 'hold still',
  done: 'calibrated', failed: 'calibration failed',
};

function el(tag, attrs = {}, ...children) {
  const e = document.createElement(tag);
  for (const [k, v] of Object.entries(attrs)) {
    if (k === 'class') e.className = v; else e.setAttribute(k, v);
  }
  e.append(...children);
  return e;
}

function fmt(x, digits) {
  return typeof x === 'number' && Number.isFinite(x) ? x.toFixed(digits) : '–';
}

class Sparkline {
  constructor(canvas) {
    this.canvas = canvas;
    this.values = [];
  }

  push(v) {
    if (!Number.isFinite(v)) return;
    this.values.push(v);
    if (this.values.length > ACC_POINTS) this.values.shift();
    this.draw();
  }

  draw() {
    const c = this.canvas, dpr = window.devicePixelRatio || 1;
    const w = c.clientWidth || 80, h = c.clientHeight || 18;
    if (c.width !== w * dpr) { c.width = w * dpr; c.height = h * dpr; }
    const g = c.getContext('2d');
    g.setTransform(dpr, 0, 0, dpr, 0, 0);
    g.clearRect(0, 0, w, h);
    const top = Math.max(2, ...this.values);         // m/s^2, at least a 2 m/s^2 scale
    g.strokeStyle = '#58a6ff';
    g.lineWidth = 1.2;
    g.beginPath();
    this.values.forEach((v, i) => {
      const x = (i / (ACC_POINTS - 1)) * (w - 1), y = h - 1 - (v / top) * (h - 3);
      if (i === 0) g.moveTo(x, y); else g.lineTo(x, y);
    });
    g.stroke();
  }
}

export class PerformerPanel {
  constructor(container, performer, sites, color, send) {
    this.id = performer.id;
    this.send = send;
    this.deadline = null;       // performance.now() ms when the calibration phase ends
    this.phaseLength = 0;
    this.dirty = false;         // the user edited the measurements: don't overwrite
    this.rows = new Map();
    this.frames = 0;
    this.framesAt = performance.now();

    const swatch = el('span', { class: 'swatch' });
    swatch.style.background = '#' + color.toString(16).padStart(6, '0');
    this.name = el('span', { class: 'name' });
    this.calibratedBadge = el('span', { class: 'badge calibrated', 'data-on': 'false' }, 'calibrated');
    this.degradedBadge = el('span', { class: 'badge degraded', 'data-on': 'false' }, 'degraded');
    const stat = (label, cls) => {
      const b = el('b', { class: cls }, '–');
      return [el('div', {}, el('span', {}, label), b), b];
    };
    const [fpsBox, fps] = stat('model fps', 'fps');
    const [latBox, lat] = stat('latency ms', 'latency');
    const [rxBox, rx] = stat('received fps', 'rx');
    Object.assign(this, { fps, lat, rx });

    const table = el('table', { class: 'sites' });
    for (const site of sites) {
      const canvas = el('canvas', { class: 'spark' });
      const state = el('td', { class: 'state' }, 'unknown');
      const rate = el('td', { class: 'rate' }, '–');
      const acc = el('td', { class: 'acc' }, '–');
      const tr = el('tr', { class: 'site', 'data-site': site, 'data-state': 'unknown' },
        el('td', {}, site.replaceAll('_', ' ')), state, rate, acc, el('td', {}, canvas));
      table.append(tr);
      this.rows.set(site, { tr, state, rate, acc, spark: new Sparkline(canvas) });
    }

    this.pose = el('select', { class: 'pose', title: 'calibration pose' },
      el('option', { value: 'tpose' }, 'T-pose'), el('option', { value: 'npose' }, 'N-pose'));
    const calibrate = el('button', { class: 'calibrate', type: 'button' }, 'Calibrate');
    calibrate.onclick = () => this.send({
      type: 'calibrate', performer: this.id, pose: this.pose.value, countdown_s: 3.0, hold_s: 3.0,
    }, 'calibrate');
    const yaw = el('button', { class: 'yaw-reset', type: 'button' }, 'Yaw reset');
    yaw.onclick = () => this.send({ type: 'yaw_reset', performer: this.id }, 'yaw reset');
    // Interactive site assignment: the server asks for one site at a time ("move the sensor
    // on your left forearm now") and writes the result to its config.
    const assign = el('button', { class: 'assign', type: 'button',
      title: 'place sensors the server could not: move each one when asked' }, 'Assign sensors');
    assign.onclick = () => this.send({ type: 'assign', performer: this.id }, 'assign');
    this.assignState = el('div', { class: 'assign-state', 'data-state': 'none' });
    this.calibState = el('div', { class: 'calib-state', 'data-state': 'none', 'data-events': '0' },
      CALIB_TEXT.none);
    this.bar = el('div');

    this.form = this._measurementsForm();
    this.root = el('section', { class: 'performer', 'data-id': String(this.id) },
      el('h2', {}, swatch, this.name, this.calibratedBadge, this.degradedBadge),
      el('div', { class: 'stats' }, fpsBox, latBox, rxBox),
      table,
      el('div', { class: 'calib' }, this.pose, calibrate, yaw, assign,
        el('div', { class: 'bar' }, this.bar), this.calibState, this.assignState),
      this.form);
    container.append(this.root);
    this.setPerformer(performer);
  }

  _measurementsForm() {
    const num = (name, min, max) => el('input', {
      name, type: 'number', min: String(min), max: String(max), step: 'any', required: '',
    });
    this.inputs = {
      sex: el('select', { name: 'sex' }, el('option', { value: '0' }, 'male'),
        el('option', { value: '1' }, 'female')),
      height: num('height', 1.0, 2.5), arm: num('arm', 0.2, 1.2), leg: num('leg', 0.3, 1.5),
    };
    this.formMsg = el('span', { class: 'msg' }, 'metres; arm: wrist to armpit, leg: ankle to hip');
    const lbl = (text, input) => el('label', {}, text, input);
    const form = el('form', { class: 'measurements' },
      lbl('sex', this.inputs.sex), lbl('height', this.inputs.height),
      lbl('arm', this.inputs.arm), lbl('leg', this.inputs.leg),
      el('div', { class: 'row' }, el('button', { type: 'submit' }, 'Apply'), this.formMsg));
    form.oninput = () => { this.dirty = true; };
    form.onsubmit = (ev) => {
      ev.preventDefault();
      const m = { sex: Number(this.inputs.sex.value) };
      for (const k of ['height', 'arm', 'leg']) m[k] = Number(this.inputs[k].value);
      this.formMsg.dataset.kind = 'info';
      this.formMsg.textContent = 'sent…';
      this.pendingMeasurements = this.send(
        { type: 'set_measurements', performer: this.id, measurements: m }, 'set measurements');
    };
    return form;
  }

  setPerformer(p) {
    this.name.textContent = `${p.name || 'performer'} #${p.id}`;
    this.calibratedBadge.dataset.on = String(Boolean(p.calibrated));
    const m = p.measurements || {};
    if (this.dirty) return;
    this.inputs.sex.value = String(m.sex ?? 0);
    for (const k of ['height', 'arm', 'leg']) {
      if (typeof m[k] === 'number') this.inputs[k].value = m[k].toFixed(3);
    }
  }

  // The server's answer to a command this panel sent (matched by id in viewer.js).
  reply(id, ok, message) {
    if (id !== this.pendingMeasurements) return;
    this.formMsg.dataset.kind = ok ? 'info' : 'error';
    this.formMsg.textContent = ok ? 'applied' : message;
    if (ok) this.dirty = false;
  }

  frame(msg) {
    this.frames++;
    this.degradedBadge.dataset.on = String(Boolean(msg.flags & 1));
    this.calibratedBadge.dataset.on = String(!(msg.flags & 4));
  }

  status(msg) {
    this.fps.textContent = fmt(msg.fps, 1);
    this.lat.textContent = fmt(msg.latency_ms, 1);
    this.degradedBadge.dataset.on = String(Boolean(msg.degraded));
    for (const s of msg.sites || []) {
      const row = this.rows.get(s.site);
      if (!row) continue;
      const state = ['streaming', 'stale', 'missing'].includes(s.state) ? s.state : 'unknown';
      row.tr.dataset.state = state;
      row.state.textContent = state;
      row.rate.textContent = `${fmt(s.rate_hz, 0)} Hz`;
      row.acc.textContent = fmt(s.acc, 1);
      row.spark.push(s.acc);
    }
    if (msg.calibration) this._calibration(msg.calibration.state, msg.calibration.remaining_s, false);
  }

  calibration(msg) {
    this.calibState.dataset.events = String(Number(this.calibState.dataset.events) + 1);
    this._calibration(msg.state, msg.remaining_s, true, msg.message);
  }

  _calibration(state, remaining, isEvent, message) {
    if (!(state in CALIB_TEXT)) return;
    const changed = state !== this.calibState.dataset.state;
    this.calibState.dataset.state = state;
    if (state === 'countdown' || state === 'holding') {
      const left = Math.max(Number(remaining) || 0, 0);
      if (changed || isEvent) this.phaseLength = Math.max(left, 0.001);
      this.deadline = performance.now() + left * 1000;
    } else {
      this.deadline = null;
      this.bar.style.width = '0';
    }
    if (state === 'done') this.calibratedBadge.dataset.on = 'true';
    this.message = message || (changed ? '' : this.message);
    this.tick();
  }

  // An ``assign`` message: the current step of interactive site assignment.
  assign(msg) {
    this.assignState.dataset.state = msg.state;
    if (msg.state === 'prompt') this.highlight(msg.site);
    else this.highlight(null);
    this.assignState.textContent = String(msg.message || '');
  }

  highlight(site) {
    for (const [name, row] of this.rows) row.tr.classList.toggle('asking', name === site);
  }

  // Called every animation frame: the countdown runs smoothly between server updates.
  tick() {
    const now = performance.now();
    if (now - this.framesAt >= 1000) {
      this.rx.textContent = fmt((this.frames * 1000) / (now - this.framesAt), 1);
      this.frames = 0;
      this.framesAt = now;
    }
    const state = this.calibState.dataset.state;
    let text = CALIB_TEXT[state];
    if (this.deadline !== null) {
      const left = Math.max((this.deadline - now) / 1000, 0);
      text += ` · ${left.toFixed(1)} s`;
      this.bar.style.width = `${(100 * (1 - left / this.phaseLength)).toFixed(1)}%`;
    }
    if (this.message) text += ` · ${this.message}`;
    if (this.calibState.textContent !== text) this.calibState.textContent = text;
  }

  // The connection dropped: nothing here is live any more.
  offline() {
    for (const row of this.rows.values()) {
      row.tr.dataset.state = 'unknown';
      row.state.textContent = 'unknown';
    }
    this.fps.textContent = this.lat.textContent = '–';
  }

  remove() { this.root.remove(); }
}
