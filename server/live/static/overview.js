// mmteleop overview: polls GET /session and GET /overview/consoles with a token.
"use strict";
const POLL_MS = 1000;
const $ = (id) => document.getElementById(id);
const esc = (s) => String(s).replace(/[&<>"']/g, (c) => ({ "&": "&amp;", "<": "&lt;", ">": "&gt;", '"': "&quot;", "'": "&#39;" })[c]);
const fmt = (v, d = 3) => (v === null || v === undefined || Number.isNaN(v) ? "–" : Number(v).toFixed(d));

function token() {
  const m = location.hash.match(/token=([^&]+)/);
  if (m) {
    sessionStorage.setItem("mmteleop-token", decodeURIComponent(m[1]));
    history.replaceState(null, "", location.pathname);  // the token leaves the address bar
  }
  return sessionStorage.getItem("mmteleop-token");
}

async function get(path) {
  const r = await fetch(path, { headers: { Authorization: "Bearer " + token() } });
  if (r.status === 401) throw Object.assign(new Error("token refused"), { auth: true });
  if (!r.ok) throw new Error(path + ": " + r.status);
  return r.json();
}

function roleOf(s, c) {
  const g = s.groups && s.groups.groups.find((g) => g.consoles.includes(c));
  if (!g) return ["monitor", "–"];
  if (g.group_kind !== "MM/SS" || g.primary === c) return ["primary", g.group_id];
  const r = s.roles[g.group_id];
  return [r && r.roles[c] ? r.roles[c] : "observer", g.group_id];
}

// The node's delay matrices (mmteleop.delays.DelayMatrix.to_dict) as one map of
// directed pairs "src>dst" [s]. T_c and T_u are indexed [src][dst]; T_d is indexed
// [console][object] but is the object -> console direction (Eq. 6), so its cell is
// "object>console". The vectors: T'_u (console -> node), object->node (object ->
// node), T'_d (node -> console), node->object (node -> object).
function delayCells(delays, node) {
  const val = {};
  for (const [kind, m] of Object.entries(delays || {})) {
    if (!m || typeof m !== "object") continue;
    for (const [a, row] of Object.entries(m)) {
      if (row && typeof row === "object") {
        for (const [b, v] of Object.entries(row)) val[kind === "T_d" ? b + ">" + a : a + ">" + b] = v;
      } else if (typeof row === "number") {
        if (kind === "object->node" || kind === "T'_u") val[a + ">" + node] = row;
        else val[node + ">" + a] = row;
      }
    }
  }
  return val;
}

// The header's clock: session time and sub-task, or that the session has ended.
// The timeline's windows: the current one, one before and four after, as sub-task index
// `first` on. A repeating schedule (period_s, a looped demo) holds one cycle; window j
// is its assignment j mod n shifted by floor(j / n) cycles (SubtaskSchedule.assignment).
function timelineWindows(schedule, subtask, t) {
  const asg = schedule.assignments, n = asg.length, per = schedule.period_s || null;
  const at = (j) => {
    const a = asg[j % n], k = Math.floor(j / n);
    return per ? { ...a, t_start: a.t_start + k * per, t_end: a.t_end + k * per } : a;
  };
  let cur = subtask;
  if (cur === null || cur === undefined) {  // between windows: the next one
    const k = per ? Math.floor(t / per) : 0;
    const i = asg.findIndex((a) => a.t_end + k * (per || 0) > t);
    cur = i >= 0 ? k * n + i : per ? (k + 1) * n : n - 1;  // or past the last window
  }
  const first = Math.max(0, cur - 1);
  const last = per ? first + 6 : Math.min(n, first + 6);
  const windows = [];
  for (let j = first; j < last; j++) windows.push(at(j));
  return { first, windows };
}

function clockText(s, health) {
  if (health && health.status === "ended") return `session ended at ${fmt(health.duration_s, 1)} s (now t = ${fmt(s.t, 1)} s)`;
  return `t = ${fmt(s.t, 1)} s · sub-task ${s.subtask ?? "–"}`;
}

function render(s, links, health) {
  $("scenario").textContent = health ? health.scenario : "";
  const ended = health && health.status === "ended";
  $("clock").textContent = clockText(s, health);
  const es = $("estop");
  es.textContent = s.estop ? `E-STOP pressed by ${(s.estop.pressers || [s.estop.by]).join(", ")}` : "e-stop: released";
  es.className = "pill " + (s.estop ? "bad" : "ok");
  // timeline
  const { first, windows: asg } = timelineWindows(s.schedule, s.subtask, s.t);
  const t0 = asg.length ? asg[0].t_start : 0, t1 = asg.length ? asg[asg.length - 1].t_end : 1;
  const pct = (t) => (100 * (t - t0)) / Math.max(1e-9, t1 - t0);
  $("timeline").innerHTML = `<div class="timeline">` + asg.map((a, i) =>
    `<div class="win${first + i === s.subtask ? " cur" : ""}" style="left:${pct(a.t_start)}%;width:${pct(a.t_end) - pct(a.t_start)}%">` +
    `${first + i}: ${fmt(a.t_start, 0)}–${fmt(a.t_end, 0)} s · ${esc(Object.entries(a.primaries || {}).map(([o, c]) => c + "→" + o).join(" "))}</div>`).join("") +
    `<div class="now" style="left:${Math.min(100, Math.max(0, pct(s.t)))}%"></div></div>` +
    (s.schedule.period_s ? `<p>the sub-tasks repeat every ${fmt(s.schedule.period_s, 0)} s until Ctrl-C (cycle ${Math.floor(s.t / s.schedule.period_s) + 1})</p>` : "");
  // groups tree
  const gs = s.groups ? s.groups.groups : [];
  $("groups").innerHTML = gs.length ? `<div class="tree"><ul>` + gs.map((g) =>
    `<li><b>${esc(g.group_id)}</b> ${esc(g.group_kind)}<ul><li>consoles: ${g.consoles.map((c) => esc(c) + (c === g.primary ? " (primary)" : "")).join(", ")}</li>` +
    `<li>objects: ${g.objects.map(esc).join(", ")}</li></ul></li>`).join("") + `</ul></div>` +
    (s.groups.unhonoured && s.groups.unhonoured.length ? `<p>not honoured: ${esc(JSON.stringify(s.groups.unhonoured))}</p>` : "")
    : ended ? `<p><b>session ended at ${fmt(health.duration_s, 1)} s</b> (the scenario's duration_s): nothing can be commanded any more</p>`
    : "<p>no sub-task running</p>";
  // parties
  const rows = s.consoles.map((c) => {
    const [role, gid] = roleOf(s, c);
    const link = links[c] ? `<a href="${esc(links[c].url)}" target="_blank">${esc(links[c].url)}</a>` : "–";
    const on = s.connected.includes(c) ? "connected" : "offline";
    return `<tr><td>${esc(c)}</td><td><span class="role ${esc(role)}">${esc(role)}</span></td><td>${esc(gid)}</td><td>${on}</td><td>${link}</td></tr>`;
  });
  $("parties").innerHTML = `<tr><th>console</th><th>role</th><th>group</th><th>link</th><th>page</th></tr>` + rows.join("") +
    s.objects.map((o) => `<tr><td>${esc(o)}</td><td>object</td><td></td><td></td><td></td></tr>`).join("") +
    `<tr><td>${esc(s.node)}</td><td>node</td><td></td><td></td><td></td></tr>`;
  // zeta and queues
  const bits = (m) => Object.entries(m).map(([k, v]) => `<span class="bit${v ? " on" : ""}" title="${esc(k)}">${esc(k)}</span>`).join("");
  $("zeta").innerHTML = `<p>o: ${bits(s.zeta.o || {})}</p><p>v: ${bits(s.zeta.v || {})}</p>`;
  $("queues").innerHTML = Object.entries(s.queues).map(([g, q]) =>
    `<p>δ<sub>${esc(g)}</sub>: ${q.length ? q.map((r) => esc(typeof r === "string" ? r : r.console_id || JSON.stringify(r))).join(" → ") : "empty"}</p>`).join("");
  // delay heat map: rows = sources, columns = destinations, all kinds merged
  const parties = [...s.consoles, ...s.objects, s.node];
  const val = delayCells(s.delays, s.node);
  const vmax = Math.max(1e-3, ...Object.values(val).filter((v) => typeof v === "number"));
  const cell = (a, b) => {
    const v = val[a + ">" + b];
    if (a === b) return `<td style="background:#f1f3f5">·</td>`;
    if (typeof v !== "number") return `<td>–</td>`;
    const x = Math.min(1, v / vmax), r = Math.round(255 * x), g = Math.round(200 * (1 - x) + 40);
    return `<td style="background:rgb(${r},${g},80);color:#fff" title="${esc(a)}→${esc(b)}">${fmt(v)}</td>`;
  };
  $("delays").innerHTML = `<table class="heat"><tr><th>from \\ to</th>${parties.map((p) => `<th>${esc(p)}</th>`).join("")}</tr>` +
    parties.map((a) => `<tr><th>${esc(a)}</th>${parties.map((b) => cell(a, b)).join("")}</tr>`).join("") + `</table>`;
  // arms
  $("arms").innerHTML = `<tr><th>arm</th><th>permitted</th><th>accepted</th><th>rejected</th><th>last sample</th><th>e-stop</th></tr>` +
    Object.entries(s.arms).map(([g, a]) => `<tr><td>${esc(g)}</td><td>${esc(a.permitted.join(", ") || "–")}</td><td>${a.accepted}</td>` +
      `<td>${a.rejected}</td><td>${a.latest ? fmt(a.latest.t_m, 2) + " s" : "–"}</td><td>${esc(a.estop_by || "–")}</td></tr>`).join("");
}

async function poll() {
  try {
    const [s, links, health] = await Promise.all([get("/session"), get("/overview/consoles"),
      fetch("/health").then((r) => r.json()).catch(() => null)]);
    $("login").hidden = true;
    $("main").hidden = false;
    render(s, links, health);
    $("status").textContent = `updated ${new Date().toLocaleTimeString()} · you: ${s.you} (${s.role})`;
  } catch (e) {
    $("status").textContent = String(e.message || e);
    if (e.auth || !token()) {
      $("login").hidden = false;
      $("login-error").textContent = token() ? "token refused" : "";
      return;  // wait for a token
    }
  }
  setTimeout(poll, POLL_MS);
}

if (typeof module !== "undefined") module.exports = { clockText, delayCells, timelineWindows };  // tests (node)
if (typeof document !== "undefined") {
  $("login").addEventListener("submit", (ev) => {
    ev.preventDefault();
    sessionStorage.setItem("mmteleop-token", $("token").value.trim());
    poll();
  });
  if (token()) poll(); else $("login").hidden = false;
}
