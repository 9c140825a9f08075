// Overview page: live strip charts of the plant and the bench's state panel.
"use strict";

(() => {
  const { $, fmt, hex, setText, el, fillList } = HMI;
  const MAX_WINDOW_S = 60;
  const DEFAULT_ELEMENTS = ["B08", "B05", "B06", "K81", "K38", "K27"];
  const BIT_ORDER = ["READY", "RUNNING", "FAULT", "ESTOP", "GUARD", "PUMP", "HEARTBEAT", "AT_SPEED"];
  const ALARM_BITS = new Set(["FAULT", "ESTOP"]);
  const PLOT_H = 138;

  let elements = DEFAULT_ELEMENTS;
  let bits = { READY: 1, RUNNING: 2, FAULT: 4, ESTOP: 8, GUARD: 16, PUMP: 32, HEARTBEAT: 64, AT_SPEED: 128 };
  let windowS = 30;

  // ---- ring buffer of samples: column 0 sim time, then the charted values ----
  // columns: t, w_in, w_out, t_in, t_out, p[0..5], a[0..5] (state number 1..4, NaN unknown)
  class Ring {
    constructor(cap, ncols) {
      this.cap = cap; this.n = 0; this.head = 0;
      this.cols = Array.from({ length: ncols }, () => new Float64Array(cap));
    }
    clear() { this.n = 0; this.head = 0; }
    push(row) {
      for (let c = 0; c < this.cols.length; c++) this.cols[c][this.head] = row[c];
      this.head = (this.head + 1) % this.cap;
      if (this.n < this.cap) this.n++;
    }
    last(c) { return this.n ? this.cols[c][(this.head - 1 + this.cap) % this.cap] : NaN; }
    // plain arrays (oldest first) of the samples with t >= t0; NaN -> null (uPlot gaps)
    since(t0) {
      const out = this.cols.map(() => []);
      const start = (this.head - this.n + this.cap) % this.cap;
      for (let i = 0; i < this.n; i++) {
        const j = (start + i) % this.cap;
        if (this.cols[0][j] < t0) continue;
        for (let c = 0; c < this.cols.length; c++) {
          const v = this.cols[c][j];
          out[c].push(Number.isNaN(v) ? null : v);
        }
      }
      return out;
    }
  }

  let ring = null;
  let charts = {};
  let latest = null;

  const stateNum = (s) => {
    const m = /^S([1-4])$/.exec(String(s));
    return m ? +m[1] : NaN;
  };
  // the six state traces sit slightly apart so that equal states stay visible
  const stateOffset = (i) => (i - (elements.length - 1) / 2) * 0.07;

  function xScaleRange(u, min, max) {
    const tmax = ring && ring.n ? ring.last(0) : 0;
    // a fresh run fills the window from the left; later the window scrolls
    return tmax < windowS ? [0, windowS] : [tmax - windowS, tmax];
  }

  function makeCharts() {
    const X = { time: false, range: xScaleRange };
    const xAxis = HMI.axis("sim time (s)", { size: 30, labelSize: 14 });
    const common = { scales: { x: X }, legend: { live: true }, cursor: { drag: { x: false, y: false } } };
    const T = { label: "t", value: (u, v) => (v == null ? "—" : v.toFixed(3) + " s") };
    const line = (label, color, unit, digits = 2) => ({
      label, stroke: color, width: 1.5, value: (u, v) => (v == null ? "—" : v.toFixed(digits) + " " + unit),
    });
    const mk = (name, opts, ncols) =>
      (charts[name] = HMI.plot($(`[data-chart="${name}"]`),
        Object.assign({}, common, opts), Array.from({ length: ncols }, () => []), PLOT_H));

    mk("speeds", {
      series: [T, line("input speed w_in", HMI.COLORS[0], "rad/s"),
        line("output speed w_out", HMI.COLORS[1], "rad/s")],
      axes: [xAxis, HMI.axis("speed (rad/s)")],
    }, 3);
    mk("torques", {
      series: [T, line("input torque t_in", HMI.COLORS[0], "N·m"),
        line("output torque t_out", HMI.COLORS[1], "N·m")],
      axes: [xAxis, HMI.axis("torque (N·m)")],
    }, 3);
    mk("pressures", {
      series: [T, ...elements.map((e, i) => line(e, HMI.COLORS[i], "bar"))],
      axes: [xAxis, HMI.axis("pressure (bar)")],
      scales: { x: X, y: { range: (u, min, max) => [Math.min(0, min), Math.max(1, max * 1.05)] } },
    }, 1 + elements.length);
    mk("states", {
      series: [T, ...elements.map((e, i) => ({
        label: e, stroke: HMI.COLORS[i], width: 1.5, paths: uPlot.paths.stepped({ align: 1 }),
        value: (u, v) => (v == null ? "—" : "S" + Math.round(v)),
      }))],
      axes: [xAxis, HMI.axis("actuator state", {
        splits: () => [1, 2, 3, 4], values: (u, vals) => vals.map((v) => "S" + v),
      })],
      scales: { x: X, y: { range: [0.6, 4.4] } },
    }, 1 + elements.length);
  }

  function buildReadouts() {
    const rp = $("#readout-p"), ra = $("#readout-a");
    rp.replaceChildren(); ra.replaceChildren();
    elements.forEach((e, i) => {
      const sw = () => el("span", { class: "sw", style: `background:${HMI.COLORS[i]}` });
      rp.append(el("tr", {}, el("td", {}, sw(), e), el("td", { class: "num", id: `v-p-${e}`, text: "—" }),
        el("td", { class: "unit", text: "bar" })));
      ra.append(el("tr", {}, el("td", {}, sw(), e), el("td", { class: "num", id: `v-a-${e}`, text: "—" })));
    });
    const lamps = $("#lamps");
    lamps.replaceChildren();
    const names = Object.keys(bits).sort((a, b) => bits[a] - bits[b]);
    for (const b of names.length ? names : BIT_ORDER) {
      lamps.append(el("div", { class: "lamp" + (ALARM_BITS.has(b) ? " alarm" : ""), id: `lamp-${b}`, text: b }));
    }
  }

  // ---- sample in: into the ring; readouts and charts follow at the next frame (<= 10 Hz) ----
  function onSample(m) {
    if (ring.n && m.t < ring.last(0) - 1e-9) ring.clear(); // reset: sim time went back
    latest = m;
    if (!ring.n || m.t > ring.last(0)) {
      const p = m.p || [], a = m.a || [];
      const row = [m.t, m.w_in, m.w_out, m.t_in, m.t_out];
      for (let i = 0; i < elements.length; i++) row.push(typeof p[i] === "number" ? p[i] : NaN);
      for (let i = 0; i < elements.length; i++) row.push(stateNum(a[i]) + stateOffset(i));
      ring.push(row.map((v) => (typeof v === "number" ? v : NaN)));
    }
    redraw();
  }

  function draw() {
    if (latest) {
      const m = latest;
      setText("#v-w_in", fmt(m.w_in)); setText("#v-w_out", fmt(m.w_out));
      setText("#v-t_in", fmt(m.t_in)); setText("#v-t_out", fmt(m.t_out));
      setText("#v-gear", m.gear == null ? "—" : String(m.gear));
      setText("#v-oil", fmt(m.oil, 1)); setText("#v-line", fmt(m.line, 2));
      setText("#v-park", m.park == null ? "—" : String(m.park));
      setText("#v-k", m.k == null ? "—" : String(m.k));
      $("#paused-note").hidden = !m.paused;
      elements.forEach((e, i) => {
        setText(`#v-p-${e}`, fmt((m.p || [])[i]));
        setText(`#v-a-${e}`, (m.a || [])[i] == null ? "—" : String(m.a[i]));
      });
    }
    if (!ring.n) return;
    const d = ring.since(ring.last(0) - windowS);
    const ne = elements.length;
    charts.speeds.setData([d[0], d[1], d[2]]);
    charts.torques.setData([d[0], d[3], d[4]]);
    charts.pressures.setData([d[0], ...d.slice(5, 5 + ne)]);
    charts.states.setData([d[0], ...d.slice(5 + ne, 5 + 2 * ne)]);
  }
  const redraw = HMI.throttledFrame(draw, 100);

  // ---- status in: the state panel ----
  function onStatus(m) {
    const st = m.status || {};
    const plc = st.plc || {}, tcu = st.tcu || {};
    setText("#v-mode", plc.mode == null ? "—" : String(plc.mode));
    const fault = plc.fault == null ? "—" : String(plc.fault);
    setText("#v-fault", fault);
    $("#v-fault").style.color = /^(NONE|OK|—)$/i.test(fault) ? "" : "var(--bad)";
    const sw = typeof plc.status_word === "number" ? plc.status_word : null;
    setText("#v-sw", sw === null ? "" : hex(sw, 4));
    for (const [name, mask] of Object.entries(bits)) {
      const lamp = $(`#lamp-${name}`);
      if (lamp) lamp.classList.toggle("on", sw !== null && (sw & mask) !== 0);
    }
    if (plc.heartbeat_watched === false) {
      setText("#v-hb", "not watched"); setText("#v-hb-unit", "");
    } else {
      setText("#v-hb", plc.heartbeat_age_s == null ? "—" : fmt(plc.heartbeat_age_s, 3));
      setText("#v-hb-unit", "s");
    }
    if (!latest && typeof plc.oil_temperature_c === "number") setText("#v-oil", fmt(plc.oil_temperature_c, 1));
    if (!latest && tcu.gear !== undefined) setText("#v-gear", tcu.gear == null ? "—" : String(tcu.gear));
    setText("#v-tcu", tcu.command_timed_out ? "TIMED OUT" : (tcu.session ? `ok · ${tcu.session}` : "ok"));
    // {"C10087": 80, ...}; a list of [code, status] or {code, status} is taken too
    let dtcs = tcu.dtcs && typeof tcu.dtcs === "object" ? Object.entries(tcu.dtcs) : [];
    if (Array.isArray(tcu.dtcs)) dtcs = tcu.dtcs.map((d) => (Array.isArray(d) ? d : [d.code ?? d.dtc ?? "?", d.status]));
    fillList($("#dtcs"), dtcs, ([code, b]) => `${code} ${hex(b)}`, "none", "alarm");
    const defects = (st.uut && st.uut.defects) || [];
    fillList($("#defects"), defects,
      (d) => [d.kind, d.element, d.value ?? d.factor].filter((x) => x !== null && x !== undefined).join(" "),
      "none", "alarm");
    // the fault layer keeps ended faults in its list; only pending and active ones are shown
    const all = Array.isArray(st.faults) ? st.faults : (st.faults && st.faults.faults) || [];
    const faults = all.filter((f) => f.state !== "ended");
    fillList($("#faults"), faults,
      (f) => `${f.name || f.endpoint + "." + f.kind}${f.state ? " · " + f.state : ""}${f.hits != null ? " · " + f.hits + " hits" : ""}`,
      "none", "alarm");
  }

  async function init() {
    let rate = 50;
    try {
      const info = await HMI.info();
      if (info.rate_hz > 0) rate = info.rate_hz;
      if (Array.isArray(info.elements) && info.elements.length) elements = info.elements;
      if (info.status_bits && typeof info.status_bits === "object") bits = info.status_bits;
    } catch (e) {
      console.warn("HMI: /api/info unavailable, using defaults", e.message);
    }
    ring = new Ring(Math.ceil(MAX_WINDOW_S * rate + rate), 5 + 2 * elements.length);
    buildReadouts();
    makeCharts();
    $("#window").addEventListener("change", (ev) => { windowS = +ev.target.value || 30; draw(); });
    windowS = +$("#window").value || 30;
    HMI.on("sample", onSample);
    HMI.on("status", onStatus);
    HMI.getJSON("/api/status").then((st) => onStatus({ status: st })).catch(() => {});
    HMI.start();
  }
  init();
})();
