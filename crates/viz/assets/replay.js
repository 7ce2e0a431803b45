"use strict";
// colmin replay: plays the episode data embedded in this page. The map is drawn once per view
// into an offscreen canvas; each animation frame copies it and draws only what moves, from the
// two recorded frames around the current time (positions interpolated, decisions held).
(function () {
  const D = JSON.parse(document.getElementById("replay-data").textContent);
  const P = PALETTE;
  const INTENTS = ["STOP", "SLOWER", "KEEP", "FASTER"];
  const INTENT_INDEX = { STOP: 0, SLOWER: 1, KEEP: 2, FASTER: 3 };
  const $ = (id) => document.getElementById(id);
  const canvas = $("canvas");
  const ctx = canvas.getContext("2d");
  const frames = D.frames;
  const times = frames.map((f) => f.t / 1000);
  const duration = times.length ? times[times.length - 1] : 0;
  const actors = new Map(D.actors.map((a) => [a.id, a]));
  const cavNames = D.meta.cavs.map((c) => c.name);
  const negs = D.negotiations;
  const state = { t: 0, playing: false, speed: 1, last: null, negShown: -2, frame: -1 };
  const view = { cx: 0, cy: 0, scale: 4, w: 1, h: 1, dpr: 1 };
  let mapLayer = null;

  const esc = (s) =>
    String(s).replace(/[&<>"']/g, (c) => ({ "&": "&amp;", "<": "&lt;", ">": "&gt;", '"': "&quot;", "'": "&#39;" })[c]);
  const fmt = (x, d) => (typeof x === "number" && isFinite(x) ? x.toFixed(d) : "–");
  const clamp = (x, a, b) => Math.max(a, Math.min(b, x));
  const intentColour = (name) => P.intents[INTENT_INDEX[name] ?? 0];
  const chip = (name) => `<span class="intent" style="background:${intentColour(name)}">${esc(name)}</span>`;

  // ---- time and frames -------------------------------------------------------------------
  function frameIndex(t) {
    let lo = 0, hi = times.length - 1;
    if (hi < 0) return -1;
    if (t <= times[0]) return 0;
    while (lo < hi) {
      const mid = (lo + hi + 1) >> 1;
      if (times[mid] <= t + 1e-9) lo = mid; else hi = mid - 1;
    }
    return lo;
  }
  function decodeActors(f) {
    const m = new Map();
    for (let k = 0; k + 4 < f.a.length; k += 5) {
      m.set(f.a[k], [f.a[k + 1] / 100, f.a[k + 2] / 100, f.a[k + 3] / 1000, f.a[k + 4] / 100]);
    }
    return m;
  }
  let nextCache = { i: -1, m: null };
  // The scene at time t: actors interpolated between the frames around t, CAV decisions and
  // conflict links as recorded at the earlier frame (they change only at control steps).
  function sceneAt(t) {
    const i = frameIndex(t);
    if (i < 0) return { actors: [], cavs: [], links: [], i };
    const f0 = frames[i];
    const f1 = frames[Math.min(i + 1, frames.length - 1)];
    const t0 = times[i], t1 = times[Math.min(i + 1, frames.length - 1)];
    const u = t1 > t0 ? clamp((t - t0) / (t1 - t0), 0, 1) : 0;
    if (nextCache.i !== i) nextCache = { i, m: decodeActors(f1) };
    const next = nextCache.m;
    const out = [];
    for (let k = 0; k + 4 < f0.a.length; k += 5) {
      const id = f0.a[k];
      let x = f0.a[k + 1] / 100, y = f0.a[k + 2] / 100, h = f0.a[k + 3] / 1000, v = f0.a[k + 4] / 100;
      const n = next.get(id);
      if (n && u > 0) {
        let dh = n[2] - h;
        while (dh > Math.PI) dh -= 2 * Math.PI;
        while (dh < -Math.PI) dh += 2 * Math.PI;
        x += (n[0] - x) * u; y += (n[1] - y) * u; h += dh * u; v += (n[3] - v) * u;
      }
      out.push({ id, x, y, h, v });
    }
    const cavs = [];
    for (let k = 0, j = 0; k + 3 < f0.c.length; k += 4, j++) {
      cavs.push({ cav: f0.c[k], intent: f0.c[k + 1], own: f0.c[k + 2], negotiated: (f0.c[k + 3] & 1) === 1, aeb: (f0.c[k + 3] & 2) === 2, plan: f0.p[j] || [] });
    }
    const links = [];
    for (let k = 0; k + 2 < f0.l.length; k += 3) links.push({ a: f0.l[k], b: f0.l[k + 1], safety: f0.l[k + 2] / 1000 });
    return { actors: out, cavs, links, i };
  }

  // ---- view ------------------------------------------------------------------------------
  function fit(box) {
    const [x0, y0, x1, y1] = box.map((v) => v / 100);
    view.cx = (x0 + x1) / 2; view.cy = (y0 + y1) / 2;
    view.scale = Math.max(0.05, Math.min(view.w / Math.max(1, x1 - x0), view.h / Math.max(1, y1 - y0)));
  }
  const sx = (x) => (x - view.cx) * view.scale + view.w / 2;
  const sy = (y) => view.h / 2 - (y - view.cy) * view.scale;
  function resize() {
    const r = canvas.getBoundingClientRect();
    view.dpr = window.devicePixelRatio || 1;
    const w = Math.max(1, Math.round(r.width)), h = Math.max(1, Math.round(r.height));
    const first = view.w === 1 && view.h === 1;
    view.w = w; view.h = h;
    canvas.width = Math.round(w * view.dpr); canvas.height = Math.round(h * view.dpr);
    if (first) fit(D.map.focus);
    mapLayer = null;
    draw();
  }

  function polyline(c, flat, div) {
    c.beginPath();
    for (let k = 0; k + 1 < flat.length; k += 2) {
      const X = sx(flat[k] / div), Y = sy(flat[k + 1] / div);
      if (k === 0) c.moveTo(X, Y); else c.lineTo(X, Y);
    }
  }

  // The map: background, junction boxes, road surface of every lane, lane centre lines,
  // crosswalks, cycle paths, and the CAVs' routes.
  function drawMap() {
    const layer = document.createElement("canvas");
    layer.width = canvas.width; layer.height = canvas.height;
    const c = layer.getContext("2d");
    c.setTransform(view.dpr, 0, 0, view.dpr, 0, 0);
    c.fillStyle = P.background;
    c.fillRect(0, 0, view.w, view.h);
    c.lineJoin = "round";
    c.fillStyle = P.junction;
    for (const j of D.map.junctions) {
      const X0 = sx(j[0] / 100), Y0 = sy(j[3] / 100), X1 = sx(j[2] / 100), Y1 = sy(j[1] / 100);
      c.fillRect(X0, Y0, X1 - X0, Y1 - Y0);
    }
    c.strokeStyle = P.road;
    c.lineCap = "butt";
    for (const l of D.map.lanes) {
      c.lineWidth = Math.max(1, (l.w / 100) * view.scale);
      polyline(c, l.p, 100);
      c.stroke();
    }
    c.strokeStyle = P.cycle_path;
    c.lineWidth = Math.max(1, 1.5 * view.scale);
    for (const p of D.map.cycle_paths) { polyline(c, p, 100); c.stroke(); }
    c.strokeStyle = P.crosswalk;
    c.lineWidth = Math.max(1, 3 * view.scale);
    c.setLineDash([0.5 * view.scale, 0.5 * view.scale]);
    for (const p of D.map.crosswalks) { polyline(c, p, 100); c.stroke(); }
    c.strokeStyle = P.lane_line;
    c.lineWidth = 1;
    for (const l of D.map.lanes) {
      c.setLineDash(l.j ? [4, 4] : []);
      polyline(c, l.p, 100);
      c.stroke();
    }
    c.setLineDash([2, 4]);
    c.strokeStyle = "rgba(0,0,0,0.35)";
    c.lineWidth = 1.5;
    for (const r of D.map.routes) { polyline(c, r, 10); c.stroke(); }
    c.setLineDash([]);
    return layer;
  }

  function box(c, a, s, fill) {
    const L = Math.max(3, (a.l / 100) * view.scale), W = Math.max(2, (a.w / 100) * view.scale);
    c.save();
    c.translate(sx(s.x), sy(s.y));
    c.rotate(-s.h);
    c.fillStyle = fill;
    c.fillRect(-L / 2, -W / 2, L, W);
    c.strokeStyle = "#111";
    c.lineWidth = 1;
    c.strokeRect(-L / 2, -W / 2, L, W);
    c.beginPath(); // the front
    c.moveTo(L / 2 - Math.min(L / 4, 4), -W / 2);
    c.lineTo(L / 2 - Math.min(L / 4, 4), W / 2);
    c.stroke();
    c.restore();
  }

  function draw() {
    if (!mapLayer) mapLayer = drawMap();
    const sc = sceneAt(state.t);
    state.frame = sc.i;
    ctx.setTransform(1, 0, 0, 1, 0, 0);
    ctx.drawImage(mapLayer, 0, 0);
    ctx.setTransform(view.dpr, 0, 0, view.dpr, 0, 0);
    const pos = new Map(sc.actors.map((s) => [s.id, s]));
    const cavActor = (k) => D.actors.find((a) => a.kind === "cav" && a.name === cavNames[k]);
    // Planned waypoints.
    for (const cs of sc.cavs) {
      ctx.strokeStyle = P.intents[cs.intent] || P.intents[0];
      ctx.fillStyle = ctx.strokeStyle;
      ctx.lineWidth = 2;
      polyline(ctx, cs.plan, 10);
      ctx.stroke();
      for (let k = 0; k + 1 < cs.plan.length; k += 2) {
        ctx.beginPath();
        ctx.arc(sx(cs.plan[k] / 10), sy(cs.plan[k + 1] / 10), 2.5, 0, 2 * Math.PI);
        ctx.fill();
      }
    }
    // Conflict links.
    ctx.setLineDash([6, 4]);
    ctx.strokeStyle = P.conflict;
    ctx.lineWidth = 2;
    ctx.font = "11px DejaVu Sans, sans-serif";
    for (const l of sc.links) {
      const a = cavActor(l.a), b = cavActor(l.b);
      const pa = a && pos.get(a.id), pb = b && pos.get(b.id);
      if (!pa || !pb) continue;
      ctx.beginPath(); ctx.moveTo(sx(pa.x), sy(pa.y)); ctx.lineTo(sx(pb.x), sy(pb.y)); ctx.stroke();
      ctx.fillStyle = P.conflict;
      ctx.fillText(`S ${l.safety.toFixed(2)}`, (sx(pa.x) + sx(pb.x)) / 2 + 4, (sy(pa.y) + sy(pb.y)) / 2 - 4);
    }
    ctx.setLineDash([]);
    // Actors.
    const intentOf = new Map(sc.cavs.map((c) => [cavNames[c.cav], c]));
    for (const s of sc.actors) {
      const a = actors.get(s.id);
      if (!a) continue;
      if (a.kind === "pedestrian") {
        ctx.fillStyle = P.pedestrian;
        ctx.beginPath();
        ctx.arc(sx(s.x), sy(s.y), Math.max(3, 0.4 * view.scale), 0, 2 * Math.PI);
        ctx.fill();
        continue;
      }
      let fill = a.kind === "cav" ? P.intents[0] : a.kind === "cyclist" ? P.cyclist : a.kind === "static" ? P.static : P.vehicle;
      const cs = a.kind === "cav" ? intentOf.get(a.name) : null;
      if (cs) fill = P.intents[cs.intent] || P.intents[0];
      box(ctx, a, s, fill);
      if (a.kind === "cav") {
        ctx.fillStyle = P.text;
        ctx.font = "bold 12px DejaVu Sans, sans-serif";
        const label = a.name + (cs && cs.negotiated ? " ⇄" : "") + (cs && cs.aeb ? " AEB" : "");
        ctx.fillText(label, sx(s.x) + 8, sy(s.y) - 8);
      }
    }
    // Collisions so far.
    for (const c of D.collisions) {
      if (c.t > state.t + 1e-9) continue;
      const X = sx(c.x), Y = sy(c.y);
      const fresh = state.t - c.t < 1.0;
      const r = Math.max(7, 1.5 * view.scale) * (fresh ? 1.6 : 1);
      ctx.fillStyle = P.collision;
      ctx.strokeStyle = "#000";
      ctx.lineWidth = 2;
      ctx.beginPath(); ctx.arc(X, Y, r, 0, 2 * Math.PI); ctx.fill(); ctx.stroke();
      ctx.beginPath();
      ctx.moveTo(X - r * 0.5, Y - r * 0.5); ctx.lineTo(X + r * 0.5, Y + r * 0.5);
      ctx.moveTo(X + r * 0.5, Y - r * 0.5); ctx.lineTo(X - r * 0.5, Y + r * 0.5);
      ctx.stroke();
    }
    $("hud").textContent = `t = ${state.t.toFixed(2)} s · frame ${sc.i + 1}/${frames.length} · ${sc.links.length} conflict link(s)`;
    $("clock").textContent = `${state.t.toFixed(1)} / ${duration.toFixed(1)} s`;
    $("scrub").value = String(state.t);
    document.body.dataset.frame = String(sc.i);
    document.body.dataset.aeb = sc.cavs.filter((c) => c.aeb).map((c) => cavNames[c.cav]).join(",");
    document.body.dataset.time = state.t.toFixed(3);
    showNegotiation();
  }

  // ---- transcript ------------------------------------------------------------------------
  function currentNegotiation(t) {
    let k = -1;
    for (let i = 0; i < negs.length; i++) if (negs[i].time_s <= t + 1e-6) k = i;
    return k;
  }
  const planText = (p) =>
    Object.keys(p || {}).map((k) => `${esc(k)} ${chip(p[k])}`).join(", ");
  function transcriptHtml(n) {
    const tr = n.transcript || {};
    let h = `<div class="neg-head" data-time="${n.time_s}"><b>${n.time_s.toFixed(1)} s</b> · ${n.members.map(esc).join(", ")}` +
      (n.latency_s ? ` · took ${n.latency_s.toFixed(2)} s (simulated)` : "") +
      ` · group safety ${fmt(n.min_safety, 2)}</div>`;
    h += `<div>Own intents: ${planText(n.initial)}</div>`;
    if (n.silent && n.silent.length) {
      h += `<div class="silent">Messages lost (V2X): ${n.silent.map(esc).join(", ")} dropped out; the others ` +
        `negotiated without them, and both sides treat each other as traffic participants</div>`;
    }
    if (!Array.isArray(tr.rounds)) {
      h += `<div class="chosen">Executed plan: ${planText(n.plan)}</div>`;
      h += `<div>This method does not negotiate in rounds; its record:</div><pre class="raw">${esc(JSON.stringify(tr, null, 1))}</pre>`;
      return h;
    }
    for (const r of tr.rounds) {
      h += `<div class="round"><h4>Round ${r.index + 1} · speaking order ${(r.order || []).map(esc).join(", ")}</h4>`;
      if (r.guidance) {
        h += `<div class="guidance"><b>Deep reflection (LDRM)</b><br>mistake: ${esc(r.guidance.mistake)}<br>` +
          `<b>rule: ${esc(r.guidance.new_rule)}</b><br>trend: ${esc(r.guidance.trend_analysis)}</div>`;
      }
      for (const p of r.proposals || []) {
        const asks = p.others && Object.keys(p.others).length ? ` (asks ${planText(p.others)})` : "";
        h += `<div class="msg"><span class="who">${esc(String(p.vehicle).toUpperCase())}</span> <span class="strat">[${esc(p.strategy)}]</span> ${chip(p.my_intent)}${asks}${p.text ? `: <q>${esc(p.text)}</q>` : ""}</div>`;
      }
      const cands = r.candidates || [];
      if (cands.length) {
        h += `<table class="cands"><tr><th>#</th><th class="plan">joint plan</th><th>S</th><th>E</th><th>C</th><th>total</th></tr>`;
        cands.forEach((c, i) => {
          const s = c.scores || {};
          h += `<tr class="${i === r.best ? "best" : ""}"><td>${i === r.best ? "★" : ""}${i + 1}</td><td class="plan">${planText(c.plan)}</td>` +
            `<td>${fmt(s.safety, 2)}</td><td>${fmt(s.efficiency, 2)}</td><td>${fmt(s.consensus, 2)}</td><td>${fmt(s.total, 3)}</td></tr>`;
        });
        h += `</table>`;
      }
      if (r.feedback && r.feedback.length) {
        h += `<div class="feedback"><b>Feedback (ESRM)</b><ul>${r.feedback.map((f) => `<li>${esc(f)}</li>`).join("")}</ul></div>`;
      }
      h += `</div>`;
    }
    const cs = tr.chosen_scores || {};
    h += `<div class="chosen"><b>Chosen plan</b>: ${planText(tr.chosen || n.plan)} · S ${fmt(cs.safety, 2)} E ${fmt(cs.efficiency, 2)} C ${fmt(cs.consensus, 2)} total ${fmt(cs.total, 3)} · ${tr.converged ? "converged" : "did not reach tau"}</div>`;
    if (tr.overconfident && tr.overconfident.length) h += `<div>Overconfident: ${tr.overconfident.map(esc).join(", ")}</div>`;
    if (tr.repairs && tr.repairs.length) {
      h += `<div class="repairs"><b>Repairs and fallbacks</b><ul>${tr.repairs.map((r) => `<li>${esc(r.role)} round ${r.round + 1}${r.vehicle ? " " + esc(r.vehicle) : ""}: ${esc(r.reason)}${r.fallback ? " (fallback)" : ""}</li>`).join("")}</ul></div>`;
    }
    const acc = tr.accounting;
    if (acc) {
      const calls = Object.values(acc.calls || {}).reduce((a, b) => a + b, 0);
      h += `<div class="acct">${calls} model calls · ${acc.prompt_tokens} prompt + ${acc.completion_tokens} completion tokens (${esc(acc.usage_source)})</div>`;
    }
    return h;
  }
  function showNegotiation() {
    const k = currentNegotiation(state.t);
    if (k === state.negShown) return;
    state.negShown = k;
    const el = $("transcript");
    if (k < 0) {
      el.innerHTML = negs.length
        ? `<p class="none">No negotiation yet; the first is at ${negs[0].time_s.toFixed(1)} s.</p>`
        : `<p class="none">No negotiation in this episode.</p>`;
      $("neg-title").textContent = "Negotiation";
    } else {
      el.innerHTML = transcriptHtml(negs[k]);
      $("neg-title").textContent = `Negotiation ${k + 1} of ${negs.length}`;
    }
    el.dataset.index = String(k);
    document.querySelectorAll("#neglist li").forEach((li, i) => li.classList.toggle("current", i === k));
    document.querySelectorAll(".mark.neg").forEach((m) => m.classList.toggle("current", Number(m.dataset.index) === k));
  }

  // ---- controls --------------------------------------------------------------------------
  function seek(t) {
    state.t = clamp(Number(t) || 0, 0, duration);
    draw();
  }
  function setPlaying(on) {
    state.playing = on && duration > 0;
    if (state.playing && state.t >= duration - 1e-9) state.t = 0;
    state.last = null;
    $("play").innerHTML = state.playing ? "&#10074;&#10074; Pause" : "&#9654; Play";
    if (state.playing) requestAnimationFrame(tick);
  }
  function tick(ts) {
    if (!state.playing) return;
    if (state.last !== null) {
      state.t = Math.min(duration, state.t + ((ts - state.last) / 1000) * state.speed);
      draw();
      if (state.t >= duration) { setPlaying(false); return; }
    }
    state.last = ts;
    requestAnimationFrame(tick);
  }

  function header() {
    const m = D.meta;
    const cav = m.cavs.map((c) => {
      const bad = c.status !== "completed";
      return `<span class="${bad ? "bad" : ""}">${esc(c.name)} ${esc(c.status)} (${fmt(c.route_completion, 0)}%)</span>`;
    }).join(", ");
    $("outcome").innerHTML = `DS <b>${fmt(m.ds, 1)}</b> · RC ${fmt(m.rc, 1)} · IS ${fmt(m.is, 3)} · ` +
      `<span class="${m.success ? "good" : "bad"}">${m.success ? "success" : "failed"}</span> · ` +
      `${m.collisions} collision(s) · ${negs.length} negotiation(s) · ${cav}` +
      (D.note ? `<div class="note">${esc(D.note)}</div>` : "");
    const sw = (c) => `<span class="sw" style="background:${c}"></span>`;
    $("legend").innerHTML = INTENTS.map((n, i) => `${sw(P.intents[i])}${n}`).join("") +
      `${sw(P.vehicle)}vehicle${sw(P.pedestrian)}pedestrian${sw(P.cyclist)}cyclist` +
      `${sw(P.conflict)}conflict${sw(P.collision)}collision` +
      `<span class="key">⇄ held by a negotiated plan · AEB emergency braking</span>`;
    const marks = $("marks");
    const at = (t) => `${duration > 0 ? (100 * t) / duration : 0}%`;
    negs.forEach((n, i) => {
      const b = document.createElement("button");
      b.type = "button";
      b.className = "mark neg";
      b.dataset.index = String(i);
      b.dataset.time = String(n.time_s);
      b.style.left = at(n.time_s);
      b.title = `negotiation ${i + 1} at ${n.time_s.toFixed(1)} s: ${n.members.join(", ")}`;
      b.addEventListener("click", () => { setPlaying(false); seek(n.time_s); });
      marks.appendChild(b);
      const li = document.createElement("li");
      li.innerHTML = `${n.time_s.toFixed(1)} s · ${n.members.map(esc).join(", ")} → ${planText(n.plan)}`;
      li.addEventListener("click", () => { setPlaying(false); seek(n.time_s); });
      $("neglist").appendChild(li);
    });
    // Emergency braking: a mark where each CAV's run of braked control steps begins.
    const braking = new Set();
    frames.forEach((f, i) => {
      const now = new Set();
      for (let k = 0; k + 3 < f.c.length; k += 4) if (f.c[k + 3] & 2) now.add(f.c[k]);
      for (const cav of now) {
        if (braking.has(cav)) continue;
        const s = document.createElement("span");
        s.className = "mark aeb";
        s.style.left = at(times[i]);
        s.title = `${cavNames[cav]} emergency braking from ${times[i].toFixed(1)} s`;
        marks.appendChild(s);
      }
      braking.clear();
      for (const cav of now) braking.add(cav);
    });
    for (const c of D.collisions) {
      const s = document.createElement("span");
      s.className = "mark col";
      s.style.left = at(c.t);
      s.title = `${c.cav} collided at ${c.t.toFixed(1)} s`;
      marks.appendChild(s);
    }
  }

  function fromHash() {
    const m = /(?:^#|&)t=([0-9.]+)/.exec(location.hash);
    if (m) seek(parseFloat(m[1]));
    if (/(?:^#|&)play(?:&|$)/.test(location.hash)) setPlaying(true);
  }

  // Zoom about the cursor, drag to pan, double-click to fit the routes again.
  canvas.addEventListener("wheel", (e) => {
    e.preventDefault();
    const r = canvas.getBoundingClientRect();
    const mx = e.clientX - r.left, my = e.clientY - r.top;
    const wx = (mx - view.w / 2) / view.scale + view.cx, wy = view.cy - (my - view.h / 2) / view.scale;
    view.scale = clamp(view.scale * Math.exp(-e.deltaY * 0.0015), 0.05, 200);
    view.cx = wx - (mx - view.w / 2) / view.scale;
    view.cy = wy + (my - view.h / 2) / view.scale;
    mapLayer = null;
    draw();
  }, { passive: false });
  let drag = null;
  canvas.addEventListener("mousedown", (e) => { drag = { x: e.clientX, y: e.clientY, cx: view.cx, cy: view.cy }; });
  window.addEventListener("mouseup", () => { drag = null; });
  window.addEventListener("mousemove", (e) => {
    if (!drag) return;
    view.cx = drag.cx - (e.clientX - drag.x) / view.scale;
    view.cy = drag.cy + (e.clientY - drag.y) / view.scale;
    mapLayer = null;
    draw();
  });
  canvas.addEventListener("dblclick", () => { fit(D.map.focus); mapLayer = null; draw(); });
  $("play").addEventListener("click", () => setPlaying(!state.playing));
  $("speed").addEventListener("change", (e) => { state.speed = Number(e.target.value) || 1; });
  const scrub = $("scrub");
  scrub.max = String(duration);
  scrub.step = String(Math.max(0.01, (D.dt || 0.2) / 4));
  scrub.addEventListener("input", () => { setPlaying(false); seek(scrub.value); });
  window.addEventListener("keydown", (e) => {
    if (e.target && e.target.tagName === "SELECT") return;
    if (e.key === " ") { e.preventDefault(); setPlaying(!state.playing); }
    else if (e.key === "ArrowRight") { setPlaying(false); seek(state.t + (D.dt || 0.2)); }
    else if (e.key === "ArrowLeft") { setPlaying(false); seek(state.t - (D.dt || 0.2)); }
  });
  window.addEventListener("hashchange", fromHash);
  window.addEventListener("resize", resize);

  header();
  resize();
  fromHash();
  // For tools and tests: the player's state, read-only, and the same seek/play the controls use.
  window.colminReplay = {
    get time() { return state.t; },
    get frame() { return state.frame; },
    get playing() { return state.playing; },
    get negotiation() { return state.negShown; },
    duration,
    frames: frames.length,
    negotiations: negs.map((n) => n.time_s),
    seek,
    play: () => setPlaying(true),
    pause: () => setPlaying(false),
  };
  document.body.dataset.ready = "1";
})();
