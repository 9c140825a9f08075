// Timing page: wake-latency and execution-time histograms, percentiles, overruns, rates.
"use strict";

(() => {
  const { $, fmt, setText, el } = HMI;
  const MAX_WINDOW_S = 60;
  // display bins: log-spaced, 10 per decade, 1 µs .. 1 s (values outside go to the end bins)
  const BIN_LO = 0, BIN_HI = 6, PER_DECADE = 10;
  const NBINS = (BIN_HI - BIN_LO) * PER_DECADE;
  // fine bins for the since-open percentiles: 100 per decade (about 2 % wide), 0.1 µs .. 10 s
  const FINE_LO = -1, FINE_HI = 7, FINE_PER = 100;
  const NFINE = (FINE_HI - FINE_LO) * FINE_PER;
  const UNITS = { modbus: "req/s", s7: "req/s", opcua: "writes/s", can_rx: "frames/s", can_tx: "frames/s",
    socketcand: "frames/s", telemetry: "msgs/s", hmi: "msgs/s", doip: "req/s", control: "req/s",
    hmi_clients: "clients" };

  let cycleHz = 1000;
  let win = "60";
  let cap = 0;
  // raw per-cycle ring of the last 60 s
  let lat, exe, ovr, skp, head = 0, n = 0;
  // since open
  const all = { lat: new Float64Array(NBINS), exe: new Float64Array(NBINS),
    latFine: new Float64Array(NFINE), exeFine: new Float64Array(NFINE),
    latMax: NaN, exeMax: NaN, n: 0, ovr: 0, skp: 0 };
  // strip: max wake latency per 100 ms
  const STRIP_N = MAX_WINDOW_S * 10;
  const stripT = new Float64Array(STRIP_N), stripV = new Float64Array(STRIP_N);
  let stripHead = 0, stripN = 0, curBucket = null, curMax = -Infinity;
  let lastK = null;
  let charts = {};

  const binOf = (v) => Math.min(NBINS - 1, Math.max(0, Math.floor((Math.log10(v) - BIN_LO) * PER_DECADE)));
  const fineOf = (v) => Math.min(NFINE - 1, Math.max(0, Math.floor((Math.log10(v) - FINE_LO) * FINE_PER)));
  const binCenters = Array.from({ length: NBINS }, (_, i) => 10 ** (BIN_LO + (i + 0.5) / PER_DECADE));
  const fineCenter = (i) => 10 ** (FINE_LO + (i + 0.5) / FINE_PER);

  function pushStrip(bucket, v) {
    stripT[stripHead] = bucket / 10; stripV[stripHead] = v;
    stripHead = (stripHead + 1) % STRIP_N;
    if (stripN < STRIP_N) stripN++;
  }

  function onTiming(m) {
    const L = m.lat_us || [], E = m.exec_us || [], O = m.overrun || [], S = m.skipped || [];
    const k0 = typeof m.k0 === "number" ? m.k0 : 0;
    if (lastK !== null && k0 < lastK) { n = 0; head = 0; stripN = 0; stripHead = 0; curBucket = null; }
    const perBucket = Math.max(1, Math.round(cycleHz / 10));
    for (let i = 0; i < L.length; i++) {
      const l = +L[i], e = +(E[i] ?? NaN), o = +(O[i] || 0), s = +(S[i] || 0);
      lat[head] = l; exe[head] = e; ovr[head] = o; skp[head] = s;
      head = (head + 1) % cap;
      if (n < cap) n++;
      if (l > 0) { all.lat[binOf(l)]++; all.latFine[fineOf(l)]++; }
      if (e > 0) { all.exe[binOf(e)]++; all.exeFine[fineOf(e)]++; }
      if (l > 0 && !(all.latMax >= l)) all.latMax = l;
      if (e > 0 && !(all.exeMax >= e)) all.exeMax = e;
      all.n++; all.ovr += o; all.skp += s;
      const b = Math.floor((k0 + i) / perBucket);
      if (curBucket !== null && b !== curBucket) {
        pushStrip(curBucket, curMax);
        if (b > curBucket + 1) pushStrip(curBucket + 1, NaN); // cycles missing: a gap, not a line
        curMax = -Infinity;
      }
      curBucket = b;
      if (l > curMax) curMax = l;
    }
    lastK = k0 + L.length;
    redraw();
  }

  // the last `count` entries of a ring array, oldest first
  function tail(arr, count) {
    const out = new Float64Array(count);
    const start = (head - count + cap) % cap;
    for (let i = 0; i < count; i++) out[i] = arr[(start + i) % cap];
    return out;
  }
  function pctSorted(sorted, q) {
    if (!sorted.length) return NaN;
    return sorted[Math.min(sorted.length - 1, Math.max(0, Math.ceil(q * sorted.length) - 1))];
  }
  function pctFine(hist, total, q) {
    if (!total) return NaN;
    const target = Math.ceil(q * total);
    let acc = 0;
    for (let i = 0; i < hist.length; i++) { acc += hist[i]; if (acc >= target) return fineCenter(i); }
    return NaN;
  }
  function histOf(values) {
    const h = new Float64Array(NBINS);
    for (const v of values) if (v > 0) h[binOf(v)]++;
    return h;
  }
  const nullZeros = (h) => Array.from(h, (c) => (c > 0 ? c : null));

  function draw() {
    let latH, exeH, stats, count, ovrW, skpW;
    if (win === "all") {
      latH = all.lat; exeH = all.exe; count = all.n; ovrW = all.ovr; skpW = all.skp;
      stats = {
        lat: [pctFine(all.latFine, all.n, 0.5), pctFine(all.latFine, all.n, 0.99), all.latMax],
        exe: [pctFine(all.exeFine, all.n, 0.5), pctFine(all.exeFine, all.n, 0.99), all.exeMax],
      };
      setText("#pct-note", "since open: p50/p99 from 2 %-wide bins; max exact");
    } else {
      count = Math.min(n, Math.round(+win * cycleHz));
      const l = tail(lat, count).filter((v) => !Number.isNaN(v)).sort();
      const e = tail(exe, count).filter((v) => !Number.isNaN(v)).sort();
      latH = histOf(l); exeH = histOf(e);
      stats = {
        lat: [pctSorted(l, 0.5), pctSorted(l, 0.99), l.length ? l[l.length - 1] : NaN],
        exe: [pctSorted(e, 0.5), pctSorted(e, 0.99), e.length ? e[e.length - 1] : NaN],
      };
      ovrW = tail(ovr, count).reduce((a, b) => a + b, 0);
      skpW = tail(skp, count).reduce((a, b) => a + b, 0);
      setText("#pct-note", `exact over the last ${count} cycles`);
    }
    ["p50", "p99", "max"].forEach((name, i) => {
      setText(`#lat-${name}`, fmt(stats.lat[i], 1));
      setText(`#exec-${name}`, fmt(stats.exe[i], 1));
    });
    setText("#overruns-win", String(ovrW));
    setText("#skipped-win", String(skpW));
    setText("#t-count", `${count} cycles (${fmt(count / cycleHz, 1)} s at ${cycleHz} Hz)`);
    charts.lat.setData([binCenters, nullZeros(latH)]);
    charts.exe.setData([binCenters, nullZeros(exeH)]);
    // strip
    const span = win === "all" ? MAX_WINDOW_S : +win;
    const xs = [], ys = [];
    const start = (stripHead - stripN + STRIP_N) % STRIP_N;
    const tEnd = stripN ? stripT[(stripHead - 1 + STRIP_N) % STRIP_N] : 0;
    for (let i = 0; i < stripN; i++) {
      const j = (start + i) % STRIP_N;
      if (stripT[j] >= tEnd - span) { xs.push(stripT[j]); ys.push(Number.isNaN(stripV[j]) ? null : stripV[j]); }
    }
    stripSpan = tEnd < span ? [0, span] : [tEnd - span, tEnd];
    charts.strip.setData([xs, ys]);
  }
  let stripSpan = [0, 60];
  const redraw = HMI.throttledFrame(draw, 250);

  function makeCharts() {
    const logX = { time: false, distr: 3, log: 10, range: () => [10 ** BIN_LO, 10 ** BIN_HI] };
    const logY = { distr: 3, log: 10, range: (u, min, max) => [0.5, Math.max(10, 10 ** Math.ceil(Math.log10(max || 1) + 0.05))] };
    const bars = uPlot.paths.bars({ size: [0.9, 100], align: 0 });
    // label the decades only (uPlot's log splits include the 2..9 multiples)
    const decade = (v) => Math.abs(Math.log10(v) - Math.round(Math.log10(v))) < 1e-6;
    const xvals = (u, splits) => splits.map((v) => (!decade(v) ? "" : v >= 1e6 ? v / 1e6 + " s" : v >= 1000 ? v / 1000 + " ms" : v + " µs"));
    const yvals = (u, splits) => splits.map((v) => (decade(v) ? v.toLocaleString("en") : ""));
    const hist = (name, label, color) => HMI.plot($(`[data-chart="${name}"]`), {
      title: label + " histogram",
      scales: { x: logX, y: logY },
      series: [
        { label: label + " (bin centre)", value: (u, v) => (v == null ? "—" : v.toFixed(1) + " µs") },
        { label: "cycles in bin", stroke: color, fill: color + "99", width: 1, paths: bars,
          fillTo: (u) => u.scales.y.min, value: (u, v) => (v == null ? "0" : String(v)) },
      ],
      axes: [HMI.axis(label + " (µs, log)", { size: 32, values: xvals }),
        HMI.axis("cycles (log)", { size: 56, values: yvals })],
      cursor: { drag: { x: false, y: false } },
    }, [binCenters, binCenters.map(() => null)], 300);
    charts.lat = hist("lat-hist", "wake latency", "#1f77b4");
    charts.exe = hist("exec-hist", "execution time", "#2ca02c");
    charts.strip = HMI.plot($('[data-chart="lat-strip"]'), {
      title: "wake latency, max per 100 ms",
      scales: { x: { time: false, range: () => stripSpan },
        y: { range: (u, min, max) => [0, Math.max(10, max * 1.1)] } },
      series: [
        { label: "cycle clock k / f", value: (u, v) => (v == null ? "—" : v.toFixed(1) + " s") },
        { label: "max wake latency", stroke: "#d62728", width: 1.5,
          value: (u, v) => (v == null ? "—" : v.toFixed(1) + " µs") },
      ],
      axes: [HMI.axis("cycle clock k / cycle_hz (s)", { size: 32 }), HMI.axis("latency (µs)", { size: 56 })],
      cursor: { drag: { x: false, y: false } },
    }, [[], []], 260);
  }

  function onStatus(m) {
    const st = m.status || {};
    if (st.overruns !== undefined) setText("#overruns", String(st.overruns));
    if (st.skipped !== undefined) setText("#skipped", String(st.skipped));
    const rates = m.rates || {};
    const body = el("tbody");
    for (const [name, v] of Object.entries(rates)) {
      body.append(el("tr", {}, el("td", { text: name }),
        el("td", { class: "num", text: typeof v === "number" ? (Number.isInteger(v) ? String(v) : v.toFixed(1)) : String(v) }),
        el("td", { class: "unit", text: UNITS[name] || "/s" })));
    }
    if (!body.children.length) body.append(el("tr", {}, el("td", { colspan: "3", class: "muted", text: "no rates" })));
    $("#rates tbody").replaceWith(body);
    if (m.hmi) setText("#hmi-clients", `HMI: ${m.hmi.clients ?? "?"} client(s), ${m.hmi.dropped ?? 0} message(s) dropped`);
  }

  async function init() {
    try {
      const info = await HMI.info();
      if (info.cycle_hz > 0) cycleHz = info.cycle_hz;
    } catch (e) {
      console.warn("HMI: /api/info unavailable, using defaults", e.message);
    }
    cap = Math.ceil(MAX_WINDOW_S * cycleHz);
    lat = new Float64Array(cap).fill(NaN); exe = new Float64Array(cap).fill(NaN);
    ovr = new Uint16Array(cap); skp = new Uint16Array(cap);
    makeCharts();
    win = $("#twindow").value;
    $("#twindow").addEventListener("change", (ev) => { win = ev.target.value; draw(); });
    HMI.on("timing", onTiming);
    HMI.on("status", onStatus);
    HMI.start();
  }
  init();
})();
