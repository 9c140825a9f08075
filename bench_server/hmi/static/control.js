// Control page: run commands, UUT defects and communication faults (each confirmed in a
// modal dialog), the last reply, and the DBC and tag map tables.
"use strict";

(() => {
  const { $, el, setText } = HMI;
  const DEFAULT_GEARS = ["1", "2", "3", "4", "5", "6", "7", "8", "9", "R"];
  // the parameter a communication fault kind is usually given with
  const PARAM_OF = { delay: "delay_ms", jitter: "jitter_ms", loss: "probability", drop: "probability",
    duplicate: "probability", corrupt_crc: "probability", freeze_counter: "probability",
    skip_counter: "probability", wrong_dlc: "dlc", bandwidth: "bytes_per_s", close: "after_requests",
    reset: "after_requests", babble: "load" };
  const PARAM_DEFAULT = { delay_ms: 5, jitter_ms: 2, probability: 0.1, dlc: 4, bytes_per_s: 10000,
    after_requests: 10, load: 0.5 };
  const INTEGER_PARAMS = new Set(["after_requests", "dlc"]);
  let info = {};
  let defects = [];

  const opt = (value, text = value) => el("option", { value, text });
  const num = (sel) => {
    const v = $(sel).value.trim();
    return v === "" ? null : Number(v);
  };

  // ---- confirmation dialog ----
  function confirmAction(title, text, body) {
    const dlg = $("#confirm");
    setText("#confirm-title", title);
    setText("#confirm-text", text);
    setText("#confirm-body", JSON.stringify(body, null, 1));
    return new Promise((resolve) => {
      const done = (ok) => {
        $("#confirm-ok").onclick = $("#confirm-cancel").onclick = dlg.oncancel = null;
        if (dlg.open) dlg.close();
        resolve(ok);
      };
      $("#confirm-ok").onclick = () => done(true);
      $("#confirm-cancel").onclick = () => done(false);
      dlg.oncancel = (ev) => { ev.preventDefault(); done(false); }; // Esc
      dlg.showModal();
      $("#confirm-cancel").focus();
    });
  }

  // ---- sending ----
  function showReply(status, text, label) {
    const r = $("#reply");
    r.textContent = text;
    r.dataset.status = String(status);
    r.className = status === 200 && text === "ok" ? "ok" : "err";
    setText("#reply-meta", `· ${label} · HTTP ${status || "—"} · ${new Date().toLocaleTimeString()}`);
  }
  async function send(label, body) {
    const headers = { "Content-Type": "application/json" };
    const tok = $("#token").value.trim();
    if (tok) headers["X-Bench-Token"] = tok;
    let resp;
    try {
      resp = await fetch("/api/control", { method: "POST", headers, body: JSON.stringify(body) });
    } catch (e) {
      showReply(0, `network error: ${e.message}`, label);
      return;
    }
    let data = null, raw = "";
    try { raw = await resp.text(); data = JSON.parse(raw); } catch { data = null; }
    if (data && data.ok === true) {
      showReply(resp.status, "ok", label);
      if (data.result) { HMI.showStatus(data.result); updateFaultNames(data.result); }
    } else if (data && data.error !== undefined) {
      showReply(resp.status, String(data.error), label);
    } else {
      showReply(resp.status, `HTTP ${resp.status}: ${raw.slice(0, 200) || resp.statusText}`, label);
    }
  }
  async function action(label, text, body) {
    if (await confirmAction(label, text, body)) await send(label, body);
  }

  // ---- forms ----
  function fillForms() {
    const gears = Array.isArray(info.gears) && info.gears.length ? info.gears : DEFAULT_GEARS;
    $("#reset-gear").replaceChildren(opt("", "(rest, no gear)"), ...gears.map((g) => opt(String(g))));
    defects = (Array.isArray(info.defects) ? info.defects : []).filter((d) => d.kind !== "none");
    $("#defect-kind").replaceChildren(...defects.map((d) => opt(d.kind)));
    onDefectKind();
    const cf = info.comm_faults || {};
    $("#comm-endpoint").replaceChildren(...(cf.endpoints || []).map((e) => opt(e)));
    onCommEndpoint();
  }
  function onDefectKind() {
    const d = defects.find((x) => x.kind === $("#defect-kind").value);
    // what the defect may name: its own `targets` (sensors, park, pump) or the elements
    const targets = d && Array.isArray(d.targets) ? d.targets : (Array.isArray(info.elements) ? info.elements : []);
    const sel = $("#defect-element"), keep = sel.value;
    sel.replaceChildren(...targets.map((e) => opt(e)));
    if (targets.includes(keep)) sel.value = keep;
    sel.disabled = !(d && d.element);
    $("#defect-value").value = d && d.value !== null && d.value !== undefined ? d.value : "";
    setText("#defect-doc", d && d.doc ? d.doc : "");
  }
  function onCommEndpoint() {
    const cf = info.comm_faults || {};
    const ep = $("#comm-endpoint").value;
    let kinds = cf.kinds || [];
    if (cf.by_endpoint && Array.isArray(cf.by_endpoint[ep])) kinds = cf.by_endpoint[ep]; // optional key
    else if (!Array.isArray(kinds)) kinds = kinds[ep] || [];
    $("#comm-kind").replaceChildren(...kinds.map((k) => opt(k)));
    onCommKind();
  }
  function onCommKind() {
    const p = PARAM_OF[$("#comm-kind").value] || "";
    $("#comm-param-name").value = p;
    onParamName();
  }
  function onParamName() {
    const p = $("#comm-param-name").value;
    $("#comm-param").disabled = !p;
    $("#comm-param").value = p ? PARAM_DEFAULT[p] ?? "" : "";
  }
  function updateFaultNames(st) {
    const all = (st && (Array.isArray(st.faults) ? st.faults : st.faults && st.faults.faults)) || [];
    const faults = all.filter((f) => f.state !== "ended");
    const sel = $("#comm-clear-name");
    const names = faults.map((f) => f.name || `${f.endpoint}.${f.kind}`);
    const key = names.join("\n");
    if (sel.dataset.key === key) return;
    sel.dataset.key = key;
    const keep = sel.value;
    sel.replaceChildren(opt("*", "* (all)"), ...names.map((n) => opt(n)));
    if (names.includes(keep)) sel.value = keep;
    else if (names.length) sel.value = names[names.length - 1];
  }

  function wireButtons() {
    $("#btn-pause").onclick = () => action("Pause", "Stop stepping the plant (the cycle goes on).", { cmd: "pause" });
    $("#btn-resume").onclick = () => action("Resume", "Step the plant again.", { cmd: "resume" });
    $("#btn-reset").onclick = () => {
      const body = { cmd: "reset" };
      const g = $("#reset-gear").value, w = num("#reset-speed");
      if (g) body.gear = g;
      if (w !== null) body.output_speed_rad_s = w;
      action("Reset plant", g ? `Reset the plant rolling in gear ${g}.` : "Reset the plant to rest.", body);
    };
    $("#btn-inject").onclick = () => {
      const kind = $("#defect-kind").value;
      const d = defects.find((x) => x.kind === kind) || {};
      const body = { cmd: "inject_fault", fault: kind };
      if (d.element) body.element = $("#defect-element").value;
      const v = num("#defect-value");
      if (v !== null) body.value = v;
      action("Inject defect", `Make the unit under test defective: ${kind}${d.element ? " on " + body.element : ""}.`, body);
    };
    $("#btn-heal").onclick = () =>
      action("Heal unit", "Remove every UUT defect.", { cmd: "inject_fault", fault: "none" });
    $("#btn-comm-add").onclick = () => {
      const fault = { endpoint: $("#comm-endpoint").value, kind: $("#comm-kind").value };
      const dir = $("#comm-direction").value;
      if (dir) fault.direction = dir;
      const p = $("#comm-param-name").value, v = num("#comm-param");
      if (p && v !== null) fault[p] = INTEGER_PARAMS.has(p) ? Math.round(v) : v;
      const dur = num("#comm-duration");
      if (dur !== null && dur > 0) fault.duration_s = dur;
      action("Start communication fault", `Impair ${fault.endpoint}: ${fault.kind}.`, { cmd: "comm_fault", fault });
    };
    $("#btn-comm-clear").onclick = () => {
      const name = $("#comm-clear-name").value || "*";
      action("Clear communication fault", name === "*" ? "End every communication fault." : `End ${name}.`,
        { cmd: "comm_clear", name });
    };
    $("#btn-comm-clear-all").onclick = () =>
      action("Clear all communication faults", "End every communication fault.", { cmd: "comm_clear", name: "*" });
    $("#defect-kind").onchange = onDefectKind;
    $("#comm-endpoint").onchange = onCommEndpoint;
    $("#comm-kind").onchange = onCommKind;
    $("#comm-param-name").onchange = onParamName;
  }

  function wireToken() {
    const t = $("#token");
    const note = () => setText("#token-note", t.value.trim()
      ? "kept for this browser tab (sessionStorage), sent as X-Bench-Token"
      : (info.token_required === false ? "the server needs no token" : "no token: the server will answer 403"));
    t.value = HMI.token();
    t.addEventListener("input", () => { HMI.setToken(t.value.trim()); note(); });
    note();
  }

  // ---- tables ----
  const cell = (v) => el("td", { text: v === null || v === undefined ? "" : String(v) });
  const ncell = (v) => el("td", { class: "num", text: v === null || v === undefined ? "" : String(v) });
  function fillDbc() {
    const body = $("#dbc-table tbody");
    body.replaceChildren();
    for (const m of info.dbc || []) {
      body.append(el("tr", { class: "msg" }, cell(m.name), cell(m.id), ncell(m.dlc),
        cell(m.cycle_ms == null ? "event" : `${m.cycle_ms} ms`), cell((m.senders || []).join(", ")),
        cell(""), cell(""), cell(""), cell("")));
      for (const s of m.signals || []) {
        body.append(el("tr", {}, el("td", { text: "\u2003" + s.name }), ncell(s.start), ncell(s.length),
          cell(s.byte_order), ncell(s.scale), ncell(s.offset), ncell(s.min), ncell(s.max), cell(s.unit)));
      }
    }
    if (!body.children.length) body.append(el("tr", {}, el("td", { colspan: "9", class: "muted", text: "no DBC" })));
  }
  function fillTags() {
    const body = $("#tag-table tbody");
    body.replaceChildren();
    for (const t of info.tags || []) {
      const range = t.min == null && t.max == null ? "" : `${t.min ?? "−∞"} … ${t.max ?? "∞"}`;
      body.append(el("tr", {}, cell(t.name), cell(t.kind), cell(t.type), cell(t.unit),
        cell(t.writable ? "yes" : "no"), cell(t.modbus), cell(t.s7), cell(t.opcua), ncell(range)));
    }
    if (!body.children.length) body.append(el("tr", {}, el("td", { colspan: "9", class: "muted", text: "no tags" })));
  }

  async function init() {
    HMI.start(); // takes the token out of the URL first
    wireButtons();
    wireToken();
    try {
      info = await HMI.info();
    } catch (e) {
      showReply(0, `cannot load /api/info: ${e.message}`, "info");
    }
    fillForms();
    fillDbc();
    fillTags();
    HMI.on("status", (m) => updateFaultNames(m.status));
    HMI.getJSON("/api/status").then(updateFaultNames).catch(() => {});
  }
  init();
})();
