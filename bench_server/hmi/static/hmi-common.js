// bench-server HMI: what every page shares (WebSocket, nav bar, token, uPlot helpers).
// Plain ES2020, no build step; the pages' own scripts use the global `HMI`.
"use strict";

const HMI = (() => {
  const $ = (sel, root = document) => root.querySelector(sel);
  const handlers = {};
  let ws = null;
  let backoff = 500;
  let lastSampleAt = 0; // performance.now() of the last sample (its t is fresher than status')
  let infoPromise = null;

  // ---- formatting and DOM ----
  function fmt(v, digits = 2) {
    if (v === null || v === undefined || Number.isNaN(v)) return "—";
    if (typeof v !== "number") return String(v);
    return v.toFixed(digits);
  }
  function hex(v, width = 2) {
    if (typeof v !== "number") return String(v);
    return "0x" + v.toString(16).toUpperCase().padStart(width, "0");
  }
  function setText(sel, text) {
    const e = typeof sel === "string" ? $(sel) : sel;
    if (e && e.textContent !== text) e.textContent = text;
  }
  function el(tag, attrs = {}, ...children) {
    const e = document.createElement(tag);
    for (const [k, v] of Object.entries(attrs)) {
      if (v === null || v === undefined || v === false) continue;
      if (k === "class") e.className = v;
      else if (k === "text") e.textContent = v;
      else e.setAttribute(k, v === true ? "" : v);
    }
    for (const c of children) e.append(c instanceof Node ? c : document.createTextNode(String(c)));
    return e;
  }
  // Fill a <ul> with one <li> per item (text from `toText`), or one "none" row.
  function fillList(ul, items, toText, noneText = "none", cls = null) {
    if (!ul) return;
    const texts = items.map(toText);
    const key = JSON.stringify(texts);
    if (ul.dataset.key === key) return;
    ul.dataset.key = key;
    ul.replaceChildren();
    if (!texts.length) ul.append(el("li", { class: "none", text: noneText }));
    for (const t of texts) ul.append(el("li", { class: cls, text: t }));
  }

  // ---- token (control page URL ?token=..., kept in sessionStorage, hidden from the URL) ----
  const TOKEN_KEY = "bench-token";
  function takeTokenFromUrl() {
    const url = new URL(location.href);
    const t = url.searchParams.get("token");
    if (t !== null) {
      sessionStorage.setItem(TOKEN_KEY, t);
      url.searchParams.delete("token");
      history.replaceState(null, "", url.pathname + url.search + url.hash);
    }
  }
  const token = () => sessionStorage.getItem(TOKEN_KEY) || "";
  const setToken = (t) => sessionStorage.setItem(TOKEN_KEY, t);

  // ---- server API ----
  async function getJSON(path) {
    const r = await fetch(path, { cache: "no-store" });
    if (!r.ok) {
      const err = new Error(`${path}: HTTP ${r.status}`);
      err.status = r.status;
      throw err;
    }
    return r.json();
  }
  function info() {
    if (!infoPromise) infoPromise = getJSON("/api/info").catch((e) => { infoPromise = null; throw e; });
    return infoPromise;
  }

  // ---- nav bar ----
  function showConn(up) {
    const c = $("#conn");
    if (!c) return;
    setText(c, up ? "live" : "disconnected");
    c.className = "badge " + (up ? "live" : "disconnected");
    const bench = $("nav .bench");
    if (bench) bench.classList.toggle("stale", !up); // the last known state, greyed out
  }
  function showSimTime(t) {
    if (typeof t !== "number") return;
    setText("#simtime", t.toFixed(3));
  }
  function showStatus(st) {
    if (!st) return;
    const s = $("#state");
    if (s && st.state !== undefined) {
      setText(s, String(st.state));
      s.className = "badge " + String(st.state).toLowerCase();
    }
    const plc = st.plc || {};
    const m = $("#mode");
    if (m && plc.mode !== undefined) {
      setText(m, String(plc.mode));
      m.className = "badge " + (/FAULT|ESTOP/i.test(String(plc.mode)) ? "fault" : "");
    }
    if (!lastSampleAt || performance.now() - lastSampleAt > 2000) showSimTime(st.sim_time_s);
  }
  // The nav bar, the same on every page: its links and the bench's state (#state, #mode,
  // #simtime, #conn); built as soon as this script runs, before the page's own script.
  const PAGES = [["/overview", "Overview"], ["/timing", "Timing"], ["/control", "Control"],
    ["/shift", "Shift"]];
  function buildNav() {
    const nav = $("nav");
    if (!nav) return;
    const item = (key, id, cls, unit) => el("span", {}, el("span", { class: "k", text: key }),
      el("span", { id, class: cls, text: "—" }), ...(unit ? [el("span", { class: "unit", text: unit })] : []));
    nav.replaceChildren(
      el("span", { class: "brand", text: "bench-server" }),
      el("span", { class: "links" }, ...PAGES.map(([href, text]) => el("a", { href, text }))),
      el("span", { class: "bench" }, item("bench", "state", "badge"), item("PLC", "mode", "badge"),
        item("sim time", "simtime", "v", "s"),
        el("span", { id: "conn", class: "badge disconnected", text: "disconnected" })));
  }
  buildNav();

  function markActiveLink() {
    for (const a of document.querySelectorAll("nav .links a")) {
      if (a.getAttribute("href") === location.pathname) a.classList.add("active");
    }
  }

  // ---- WebSocket with reconnect ----
  function on(type, fn) { (handlers[type] = handlers[type] || []).push(fn); }
  function dispatch(msg) {
    for (const fn of handlers[msg.type] || []) {
      try { fn(msg); } catch (e) { console.error(`HMI ${msg.type} handler:`, e); }
    }
  }
  function connect() {
    // only what this page listens to (and the status of the nav bar): less for both ends
    const topics = [...new Set(["status", ...Object.keys(handlers)])]
      .filter((t) => ["sample", "timing", "status", "shift"].includes(t));
    const url = (location.protocol === "https:" ? "wss://" : "ws://") + location.host +
      "/ws?topics=" + topics.join(",");
    ws = new WebSocket(url);
    ws.onopen = () => { backoff = 500; showConn(true); dispatch({ type: "open" }); };
    ws.onmessage = (ev) => {
      let msg;
      try { msg = JSON.parse(ev.data); } catch { return; }
      if (!msg || typeof msg.type !== "string") return;
      if (msg.type === "sample") {
        const now = performance.now();
        if (now - lastSampleAt > 200) { lastSampleAt = now; showSimTime(msg.t); } // <= 5 Hz
      }
      if (msg.type === "status") showStatus(msg.status);
      dispatch(msg);
    };
    ws.onclose = () => {
      showConn(false);
      dispatch({ type: "close" });
      setTimeout(connect, backoff);
      backoff = Math.min(backoff * 2, 8000);
    };
    ws.onerror = () => { /* onclose follows and reconnects */ };
  }

  // ---- redraw at most every `minMs` (requestAnimationFrame, only when something changed) ----
  function throttledFrame(draw, minMs = 50) {
    let dirty = false, pending = false, last = 0;
    function tick(now) {
      pending = false;
      if (!dirty) return;
      if (now - last < minMs) { pending = true; requestAnimationFrame(tick); return; }
      last = now; dirty = false;
      try { draw(); } catch (e) { console.error("HMI draw:", e); }
    }
    return () => {
      dirty = true;
      if (!pending) { pending = true; requestAnimationFrame(tick); }
    };
  }

  // ---- uPlot helpers ----
  const COLORS = ["#1f77b4", "#d62728", "#2ca02c", "#9467bd", "#ff7f0e", "#17becf", "#8c564b", "#e377c2"];
  const AXIS = { stroke: "#33404d", font: "12px system-ui, 'DejaVu Sans', sans-serif",
    labelFont: "600 12px system-ui, 'DejaVu Sans', sans-serif",
    grid: { stroke: "#e3e8ee", width: 1 }, ticks: { stroke: "#c3ccd6", width: 1, size: 4 } };
  function axis(label, extra = {}) {
    return Object.assign({}, AXIS, { label, labelSize: 18, size: 50, gap: 3 }, extra);
  }
  // A uPlot in `container` that follows the container's width (`height` px of plot).
  function plot(container, opts, data, height) {
    const w = Math.max(200, container.clientWidth || 600);
    const u = new uPlot(Object.assign({ width: w, height, pxAlign: 1 }, opts), data, container);
    let lastW = w;
    const ro = new ResizeObserver(() => {
      const nw = Math.max(200, container.clientWidth);
      if (Math.abs(nw - lastW) > 2) { lastW = nw; u.setSize({ width: nw, height }); }
    });
    ro.observe(container);
    return u;
  }
  function start() {
    takeTokenFromUrl();
    markActiveLink();
    showConn(false);
    getJSON("/api/status").then(showStatus).catch(() => {});
    connect();
  }

  return { $, fmt, hex, setText, el, fillList, token, setToken, getJSON, info, on, start,
    throttledFrame, plot, axis, COLORS, showStatus };
})();
