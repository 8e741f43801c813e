// twinrig operator station: live (websocket from the supervisor) or a finished run (/api/run).
"use strict";
(function () {
  const $ = (id) => document.getElementById(id);
  const WINDOW_S = 30;
  const mm = (x) => (x == null ? null : x * 1e3);
  const bar = (x) => (x == null ? null : x * 1e-5);
  const fmt = (x, d = 2) => (x == null || !isFinite(x) ? "—" : x.toFixed(d));
  const ms = (x) => (x == null ? "—" : (x * 1e3).toFixed(2) + " ms");
  let mode = "live", user = null, profiles = [], live = null, lastSample = null;

  // ---- trends (uPlot)
  const charts = {};
  const CHARTS = [
    ["pos", "Positions and reference [mm]", [["y1", "y1", "#1767c2", mm], ["y2", "y2", "#e07b00", mm],
      ["ref", "reference", "#444", mm, [6, 4]]]],
    ["sync", "Synchronisation error y1 − y2 [mm]", [["sync", "sync error", "#c2185b", mm]]],
    ["valve", "Valve commands [V]", [["v1", "valve 1", "#1767c2"], ["v2", "valve 2", "#e07b00"]]],
    ["p", "Pressures [bar]", [["ps1", "supply 1", "#2e7d32"], ["ps2", "supply 2", "#81c784", null, [4, 3]],
      ["pa1", "A 1", "#1767c2", bar], ["pb1", "B 1", "#64b5f6", bar], ["pa2", "A 2", "#e07b00", bar],
      ["pb2", "B 2", "#ffb74d", bar]]],
    ["dz", "Dead-zone break-points, estimated [V]", [["dzr1", "right 1", "#1767c2"],
      ["dzl1", "left 1", "#1767c2", null, [5, 3]], ["dzr2", "right 2", "#e07b00"],
      ["dzl2", "left 2", "#e07b00", null, [5, 3]]]],
  ];
  const data = {};  // key -> array, plus t
  function resetData() { data.t = []; for (const [, , ss] of CHARTS) for (const s of ss) data[s[0]] = []; }
  resetData();

  function makeCharts(timeAxis) {
    for (const [id, title, ss] of CHARTS) {
      const el = $("chart-" + id);
      const opts = {
        title, width: Math.max(300, el.clientWidth - 16), height: id === "pos" ? 210 : 150,
        scales: { x: { time: timeAxis } }, legend: { live: false },
        series: [{}].concat(ss.map(([, label, stroke, , dash]) => ({ label, stroke, width: 1.6, dash,
          spanGaps: false, value: (u, v) => fmt(v) }))),
        axes: [{}, { size: 56, space: 18 }],
      };
      charts[id] = new uPlot(opts, [[]].concat(ss.map(() => [])), el);
    }
    window.addEventListener("resize", () => {
      for (const [id] of CHARTS) charts[id].setSize({ width: Math.max(300, $("chart-" + id).clientWidth - 16),
        height: id === "pos" ? 210 : 150 });
    });
  }
  function redraw() {
    for (const [id, , ss] of CHARTS) charts[id].setData([data.t].concat(ss.map((s) => data[s[0]])));
  }
  function push(s) {
    const scaleOf = {};
    for (const [, , ss] of CHARTS) for (const x of ss) scaleOf[x[0]] = x[3];
    const get = {
      y1: s.y1, y2: s.y2, ref: s.ref, sync: s.sync, v1: s.v1, v2: s.v2, ps1: bar(s.ps1), ps2: bar(s.ps2),
      pa1: s.pa1, pb1: s.pb1, pa2: s.pa2, pb2: s.pb2,
      dzr1: s.dz1 && s.dz1[0], dzl1: s.dz1 && s.dz1[1], dzr2: s.dz2 && s.dz2[0], dzl2: s.dz2 && s.dz2[1],
    };
    data.t.push(s.t);
    for (const k in get) { const f = scaleOf[k]; const v = get[k] == null ? null : get[k]; data[k].push(f && v != null ? f(v) : v); }
    while (data.t.length && data.t[0] < s.t - WINDOW_S) { data.t.shift(); for (const k in get) data[k].shift(); }
  }

  // ---- panels
  const STEPS = ["OFF", "PUMP_STARTING", "PRESSURISED", "READY", "RUNNING", "STOPPING"];
  $("steps").innerHTML = STEPS.map((n) => `<li data-step="${n}">${n.replace("_", " ").toLowerCase()}</li>`).join("");
  function showStep(name) {
    const at = STEPS.indexOf(name);
    for (const li of $("steps").children) {
      const i = STEPS.indexOf(li.dataset.step);
      li.className = i === at ? "now" : at > 0 && i < at && name !== "STOPPING" ? "done" : "";
    }
    $("steps").classList.toggle("tripped", name === "FAULT" || name === "ESTOP");
  }
  function setState(name, phase, profile, profileT) {
    showStep(name);
    const el = $("state");
    el.textContent = name || "—"; el.className = "state " + (name || "");
    $("phase").textContent = phase || "—";
    $("profile").textContent = profile || "none";
    $("profile-t").textContent = profileT == null ? "" : profileT.toFixed(1) + " s";
  }
  const VALUES = [["y1", "y1 [mm]", (s) => fmt(mm(s.y1))], ["y2", "y2 [mm]", (s) => fmt(mm(s.y2))],
    ["ref", "reference [mm]", (s) => fmt(mm(s.ref))], ["sync", "sync error [mm]", (s) => fmt(mm(s.sync), 3)],
    ["v1", "valve 1 [V]", (s) => fmt(s.v1)], ["v2", "valve 2 [V]", (s) => fmt(s.v2)]];
  $("values").innerHTML = VALUES.map(([k, l]) => `<div><span class="k">${l}</span><span class="v" id="val-${k}">—</span></div>`).join("");
  function showValues(s) { for (const [k, , f] of VALUES) $("val-" + k).textContent = f(s); }

  const IO = [["pump running", "di", "pump_running_ax"], ["pressure switch", "di", "pressure_ok_ax"],
    ["amplifier enabled", "di", "amp_enabled_ax"], ["limit min", "di", "limit_min_ax", true],
    ["limit max", "di", "limit_max_ax", true], ["motor contactor", "do", "motor_contactor_ax"],
    ["unloading valve closed", "do", "unload_valve_ax"], ["amplifier enable", "do", "amp_enable_ax"]];
  function lamp(on, alarm) { return `<span class="lamp${alarm ? " alarm" : ""}${on ? " on" : ""}"></span>`; }
  function showIo(s) {
    $("io").innerHTML = IO.map(([label, img, key, alarm]) => `<tr><td>${label} <span class="muted">${img.toUpperCase()}</span></td>` +
      [1, 2].map((a) => `<td>${lamp(s[img] && s[img][key + a], alarm)}</td>`).join("") + "</tr>").join("");
    $("lamp-estop").className = "lamp alarm" + (s.di && s.di.estop_pressed ? " on" : "");
    $("lamp-estopcmd").className = "lamp alarm" + (s.do && s.do.estop_cmd ? " on" : "");
  }
  const ms2 = (x) => (x == null ? "—" : (x * 1e3).toFixed(2));
  function pct(p) { return p ? `${ms2(p.p50)} / ${ms2(p.p99)} / ${ms2(p.max)} ms` : "—"; }
  function showTiming(rows) {
    $("timing").innerHTML = rows.map(([k, v, warn]) => `<tr><td>${k}</td><td class="${warn ? "warn" : ""}">${v}</td></tr>`).join("");
  }
  function liveTiming(tm) {
    const b = tm.bus || {};
    showTiming([
      ["<b>control loop, seen on the bus</b> <span class=muted>p50 / p99 / max</span>", ""],
      ["command cadence jitter", pct(b.cadence_s)], ["round trip", pct(b.round_trip_s)],
      ["sensor age at command", pct(b.sensor_age_s)],
      ["missed periods", b.missed_periods == null ? "—" : b.missed_periods, b.missed_periods > 0],
      ["bus load (1 s)", b.bus_load == null ? "—" : (b.bus_load * 100).toFixed(1) + " %"],
      ["<b>supervisor scan</b>", ""], ["scan lateness", pct(tm.scan_lateness_s)],
      ["missed scans", tm.missed_scans, tm.missed_scans > 0],
      ["heartbeat age emulator", ms(tm.hb_age_emulator_s), tm.hb_age_emulator_s > 0.2],
      ["heartbeat age controller", ms(tm.hb_age_controller_s), tm.hb_age_controller_s > 0.2],
    ]);
  }
  function clock(t) { return t == null ? "—" : new Date(t * 1000).toLocaleTimeString([], { hour12: false }) + "." + String(Math.floor((t % 1) * 1000)).padStart(3, "0"); }
  function esc(x) { return String(x).replace(/[&<>"]/g, (c) => ({ "&": "&amp;", "<": "&lt;", ">": "&gt;", '"': "&quot;" })[c]); }
  function showAlarms(list) {
    const rows = list.slice().reverse();
    const active = list.filter((e) => e.cleared == null).length;
    const unack = list.filter((e) => e.acked_by == null).length;
    $("alarm-count").textContent = list.length ? `${active} active, ${unack} unacknowledged` : "";
    $("alarms").innerHTML = rows.length ? rows.map((e) => {
      const cls = [e.cleared == null ? "active" : "cleared", e.acked_by == null ? "unack" : ""].join(" ");
      const status = (e.cleared == null ? "latched" : "cleared " + clock(e.cleared)) +
        (e.acked_by ? `<span class="text">ack ${esc(e.acked_by)} ${clock(e.acked_t)}</span>` : "");
      const ack = e.acked_by == null && user && mode === "live"
        ? `<button class="ack" data-name="${esc(e.name)}" data-t="${e.t}">Ack</button>` : "";
      return `<tr class="${cls}" data-alarm="${esc(e.name)}"><td>${clock(e.t)}</td><td>${esc(e.name)}<span class="text">${esc(e.text)} · ${esc(e.reaction)}</span></td><td>${status}</td><td>${ack}</td></tr>`;
    }).join("") : '<tr><td colspan="4" class="muted">none</td></tr>';
    for (const b of document.querySelectorAll("button.ack")) {
      b.onclick = () => post("/api/ack", { name: b.dataset.name, t: parseFloat(b.dataset.t) });
    }
  }

  // ---- login and commands
  async function post(url, body) {
    const r = await fetch(url, { method: "POST", headers: { "Content-Type": "application/json" },
      body: JSON.stringify(body), credentials: "same-origin" });
    let j = {}; try { j = await r.json(); } catch (e) { j = { error: await r.text().catch(() => r.statusText) }; }
    j.status = r.status; return j;
  }
  function showUser() {
    $("login").classList.toggle("hidden", !!user || mode !== "live");
    $("whoami").classList.toggle("hidden", !user);
    $("user-name").textContent = user ? "operator: " + user : "";
    const can = !!user && mode === "live";
    for (const b of document.querySelectorAll("button.op")) b.disabled = !can;
    $("profile-select").disabled = !can;
    $("ro").textContent = mode !== "live" ? "a finished run: read-only" : can ? "" : "read-only: log in to operate";
    if (live) showAlarms(live);
  }
  $("login").onsubmit = async (ev) => {
    ev.preventDefault();
    const r = await post("/api/login", { user: $("user").value, password: $("password").value });
    $("password").value = "";
    if (r.user) { user = r.user; showUser(); result("logged in as " + user, true); }
    else result(r.error || "login refused", false);
  };
  $("logout-btn").onclick = async () => { await post("/api/logout", {}); user = null; showUser(); };
  function result(text, ok) { const el = $("result"); el.textContent = text; el.className = "result" + (ok ? "" : " refused"); }
  async function command(kind, profile) {
    const r = await post("/api/command", { kind, profile });
    if (r.status !== 200) return result(`${kind}: ${r.error || r.status}`, false);
    result(`${kind.toUpperCase()}${profile ? " " + profile : ""}: ${r.accepted ? "accepted" : "refused"}` +
      (r.reason ? ` — ${r.reason}` : "") + (r.state ? ` (${r.state})` : ""), r.accepted);
  }
  $("start-btn").onclick = () => command("start");
  $("stop-btn").onclick = () => command("stop");
  $("reset-btn").onclick = () => command("reset");
  $("estop-btn").onclick = () => command("estop");
  $("profile-btn").onclick = () => command("profile", $("profile-select").value);

  // ---- live
  let dirty = false;
  function onSample(s) {
    lastSample = s; push(s); dirty = true;
    setState(s.state, s.phase, s.profile, s.profile_t);
    showValues(s); showIo(s); liveTiming(s.timing);
    if (s.profile && $("profile-select").dataset.touched !== "1") $("profile-select").value = s.profile;
  }
  function connect() {
    const ws = new WebSocket((location.protocol === "https:" ? "wss://" : "ws://") + location.host + "/ws");
    ws.onopen = () => { $("conn").textContent = "live"; $("conn").className = "ok"; };
    ws.onclose = () => { $("conn").textContent = "disconnected"; $("conn").className = "bad"; setTimeout(connect, 1000); };
    ws.onmessage = (ev) => {
      const m = JSON.parse(ev.data);
      if (m.type === "history") { resetData(); for (const s of m.samples) push(s); if (m.samples.length) onSample(m.samples[m.samples.length - 1]); live = m.alarms; showAlarms(live); dirty = true; }
      else if (m.type === "s") onSample(m.s);
      else if (m.type === "alarms") { live = m.alarms; showAlarms(live); }
    };
  }
  setInterval(() => { if (dirty) { dirty = false; redraw(); } }, 100);  // 10 Hz redraw

  // ---- a finished run
  function showRun(run) {
    const s = run.series, n = (s.t || []).length;
    data.t = s.t || [];
    for (const [, , ss] of CHARTS) for (const [k, , , f] of ss) {
      const src = s[k] || new Array(n).fill(null);
      data[k] = k.startsWith("ps") ? src.map(bar) : f ? src.map(f) : src;
    }
    redraw();
    const ev = run.events || [], last = ev[ev.length - 1];
    const m = run.metrics || {}, tm = m.timing || {};
    setState(last ? last.state : (m.completed ? "COMPLETED" : "INCOMPLETE"), m.stop_reason || (m.completed ? "run completed" : "run cut short"),
      `${m.scenario || "?"} / ${m.sync || "?"}`, m.duration_s);
    const lastRow = {}; for (const k in s) lastRow[k] = s[k][n - 1];
    showValues(lastRow);
    showTiming([
      ["<b>controller, its own clock</b> <span class=muted>p50 / p99 / max</span>", ""],
      ["tick lateness", pct(tm.lateness_s)], ["compute", pct(tm.compute_s)],
      ["round trip", pct(tm.round_trip_s)], ["sensor age", pct(tm.sensor_age_s)],
      ["periods", tm.ticks == null ? "—" : tm.ticks], ["missed periods", tm.missed_periods ?? "—", tm.missed_periods > 0],
      ["GC longest pause", tm.gc && tm.gc.max_pause_s != null ? ms(tm.gc.max_pause_s) : "—"],
    ]);
    const alarms = [];
    for (const e of ev) for (const a of e.tripped || []) alarms.push({ name: a, text: "", reaction: e.state, t: e.t, cleared: null, acked_by: "—" });
    live = alarms; showAlarms(alarms);
    $("events-panel").classList.remove("hidden");
    $("io-panel").classList.add("hidden");
    $("events").innerHTML = ev.map((e) => `<tr><td>${clock(e.t)}</td><td>${esc(e.state)}</td><td class="muted">${esc(e.phase || "")}</td><td>${esc((e.tripped || []).join(", "))}</td></tr>`).join("");
    $("conn").textContent = "finished run"; $("conn").className = "ok";
  }

  async function init() {
    const h = await (await fetch("/api/hello", { credentials: "same-origin" })).json();
    mode = h.mode; user = h.user; profiles = h.profiles;
    $("mode").textContent = h.title ? h.title : "";
    $("profile-select").innerHTML = profiles.map((p) => `<option>${esc(p)}</option>`).join("");
    $("profile-select").onchange = () => { $("profile-select").dataset.touched = "1"; };
    makeCharts(mode === "live");
    showUser();
    if (mode === "live") connect();
    else showRun(await (await fetch("/api/run")).json());
  }
  init();
})();
