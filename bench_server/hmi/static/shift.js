// Shift page: the last completed shift, frozen like a paper figure (hold / follow latest).
"use strict";

(() => {
  const { $, fmt, setText } = HMI;
  const DEFAULT_ELEMENTS = ["B08", "B05", "B06", "K81", "K38", "K27"];
  let elements = DEFAULT_ELEMENTS;
  let hold = false;
  let shown = null;   // the shift in the figure
  let newest = null;  // the newest shift received
  let charts = [];

  // dashed vertical markers: the trigger (0 ms) and the sync time
  function markers(syncMs) {
    return {
      draw: [(u) => {
        const { ctx, bbox } = u;
        const marks = [[0, "#555", "trigger"]];
        if (typeof syncMs === "number") marks.push([syncMs, "#c5221f", "sync"]);
        ctx.save();
        ctx.setLineDash([5, 4]);
        ctx.lineWidth = 1;
        ctx.font = `${11 * devicePixelRatio}px system-ui, sans-serif`;
        ctx.textAlign = "left";
        ctx.textBaseline = "top";
        for (const [x, color, text] of marks) {
          const px = Math.round(u.valToPos(x, "x", true));
          if (px < bbox.left || px > bbox.left + bbox.width) continue;
          ctx.strokeStyle = color; ctx.fillStyle = color;
          ctx.beginPath(); ctx.moveTo(px, bbox.top); ctx.lineTo(px, bbox.top + bbox.height); ctx.stroke();
          ctx.fillText(text, px + 4 * devicePixelRatio, bbox.top + 2 * devicePixelRatio);
        }
        ctx.restore();
      }],
    };
  }

  function build(s) {
    for (const c of charts) c.destroy();
    charts = [];
    const t = s.t_ms || [];
    const xr = t.length ? [t[0], t[t.length - 1]] : [0, 1];
    const X = { time: false, range: () => xr };
    const xAxis = HMI.axis("time from shift trigger (ms)", { size: 32 });
    const T = { label: "t", value: (u, v) => (v == null ? "—" : v.toFixed(1) + " ms") };
    const line = (label, color, unit, extra = {}) => Object.assign({
      label, stroke: color, width: 2, value: (u, v) => (v == null ? "—" : v.toFixed(2) + " " + unit),
    }, extra);
    const hooks = markers(s.sync_ms);
    const common = { scales: { x: X }, hooks, cursor: { drag: { x: false, y: false } } };
    const p = s.p || {};
    const focus = [s.off, s.on].filter((e) => e && p[e]);
    const names = elements.filter((e) => p[e]).concat(Object.keys(p).filter((e) => !elements.includes(e)));
    const roles = { [s.off]: " (off-going)", [s.on]: " (on-coming)" };
    const pSeries = names.map((e, i) => line(e + (roles[e] || ""), HMI.COLORS[elements.indexOf(e) >= 0 ? elements.indexOf(e) : i], "bar", {
      show: !focus.length || focus.includes(e),
      dash: e === s.off ? [8, 4] : undefined,
      width: focus.includes(e) ? 2.2 : 1.2,
    }));
    charts.push(HMI.plot($('[data-chart="shift-pressures"]'), Object.assign({}, common, {
      series: [T, ...pSeries],
      axes: [xAxis, HMI.axis("pressure (bar)")],
      scales: { x: X, y: { range: (u, min, max) => [Math.min(0, min), max * 1.08 || 1] } },
    }), [t, ...names.map((e) => p[e])], 210));
    charts.push(HMI.plot($('[data-chart="shift-speeds"]'), Object.assign({}, common, {
      series: [T, line("input speed w_in", HMI.COLORS[0], "rad/s"), line("output speed w_out", HMI.COLORS[1], "rad/s")],
      axes: [xAxis, HMI.axis("speed (rad/s)")],
    }), [t, s.w_in || [], s.w_out || []], 180));
    charts.push(HMI.plot($('[data-chart="shift-torque"]'), Object.assign({}, common, {
      series: [T, line("output torque t_out", HMI.COLORS[2], "N·m")],
      axes: [xAxis, HMI.axis("torque (N·m)")],
    }), [t, s.t_out || []], 170));
  }

  const arrow = (s) => `${s.from ?? "?"}→${s.to ?? "?"}`;
  const finite = (a) => (a || []).filter((v) => typeof v === "number" && Number.isFinite(v));

  function show(s) {
    shown = s;
    $("#shift-none").hidden = true;
    $("#shift-figure").hidden = false;
    setText("#shift-title", `Shift ${arrow(s)} at t = ${fmt(s.t0_s, 3)} s`);
    const sub = [`off-going ${s.off ?? "—"}`, `on-coming ${s.on ?? "—"}`,
      typeof s.sync_ms === "number" ? `sync after ${fmt(s.sync_ms, 1)} ms` : "no sync time"];
    setText("#shift-sub", sub.join(" · "));
    setText("#f-gears", arrow(s));
    setText("#f-off", s.off ?? "—");
    setText("#f-on", s.on ?? "—");
    setText("#f-t0", fmt(s.t0_s, 3));
    setText("#f-sync", typeof s.sync_ms === "number" ? fmt(s.sync_ms, 1) : "—");
    const t = s.t_ms || [];
    setText("#f-span", t.length ? `${fmt(t[0], 0)} … ${fmt(t[t.length - 1], 0)}` : "—");
    setText("#f-dt", fmt(s.dt_ms, 2));
    const w = finite(s.w_in);
    setText("#f-win", w.length ? `${fmt(w[0], 1)} / ${fmt(w[w.length - 1], 1)}` : "—");
    const tq = finite(s.t_out);
    setText("#f-tout", tq.length ? `${fmt(Math.min(...tq), 0)} / ${fmt(Math.max(...tq), 0)}` : "—");
    build(s);
    updateHoldNote();
  }

  function updateHoldNote() {
    const b = $("#shift-hold");
    b.textContent = hold ? "Follow latest" : "Hold";
    b.setAttribute("aria-pressed", String(hold));
    let note = hold ? "holding this shift" : "following the latest shift";
    if (hold && newest && newest !== shown) note += ` — newer: ${arrow(newest)} at t = ${fmt(newest.t0_s, 3)} s`;
    setText("#shift-follow-note", note);
  }

  function receive(s) {
    if (!s || typeof s !== "object") return;
    newest = s;
    if (!hold || !shown) show(s);
    else updateHoldNote();
  }

  async function init() {
    try {
      const info = await HMI.info();
      if (Array.isArray(info.elements) && info.elements.length) elements = info.elements;
    } catch (e) {
      console.warn("HMI: /api/info unavailable, using defaults", e.message);
    }
    $("#shift-hold").addEventListener("click", () => {
      hold = !hold;
      if (!hold && newest && newest !== shown) show(newest);
      else updateHoldNote();
    });
    HMI.on("shift", (m) => receive(m.shift));
    // The server sends the last shift on connect, so no GET /api/shift (whose 404 before
    // the first shift would show as a console error).
    HMI.start();
  }
  init();
})();
