// The dashboard page: one WebSocket, one handler per view. Data from the robot (transcripts are typed or spoken
// by people) is only ever shown with textContent, canvas text or image src set to our own data: URLs.
"use strict";
(function () {
  const token = new URLSearchParams(location.search).get("token") || "";
  const SVG = "http://www.w3.org/2000/svg";
  const $ = (id) => document.getElementById(id);
  const el = (tag, cls, text) => {
    const e = document.createElement(tag);
    if (cls) e.className = cls;
    if (text !== undefined && text !== null) e.textContent = String(text);
    return e;
  };
  const svg = (tag, attrs) => {
    const e = document.createElementNS(SVG, tag);
    for (const [k, v] of Object.entries(attrs || {})) e.setAttribute(k, String(v));
    return e;
  };
  const pct = (x) => Math.round(100 * x) + " %";
  const isJpeg = (u) => typeof u === "string" && u.startsWith("data:image/jpeg;base64,");

  const state = { frames: 0, arrivals: [], utterance: null, active: new Set(), statuses: {}, pose: null };
  const panelHandlers = {};

  // -- 1 camera -------------------------------------------------------------------------------------------------
  const cam = $("camera");
  let decoding = false, pendingFrame = null;
  function showFrame(m) {
    if (!isJpeg(m.jpeg)) return;
    if (decoding) { pendingFrame = m; return; }  // newest wins; never queue frames in the page
    decoding = true;
    const img = new Image();
    const done = () => {
      decoding = false;
      if (pendingFrame) { const p = pendingFrame; pendingFrame = null; showFrame(p); }
    };
    img.onload = () => { drawFrame(img, m); done(); };
    img.onerror = done;
    img.src = m.jpeg;
  }
  function drawFrame(img, m) {
    if (cam.width !== m.w || cam.height !== m.h) { cam.width = m.w; cam.height = m.h; }
    const g = cam.getContext("2d");
    g.drawImage(img, 0, 0, m.w, m.h);
    const sx = m.w / (m.image_w || m.w), sy = m.h / (m.image_h || m.h);
    g.lineWidth = Math.max(2, m.w / 320);
    g.font = `${Math.max(12, Math.round(m.w / 40))}px sans-serif`;
    for (const b of m.boxes || []) {
      const speaker = b.id !== null && b.id === m.speaker;
      g.strokeStyle = speaker ? "#3cc36b" : "#ffd34d";
      g.strokeRect(b.x1 * sx, b.y1 * sy, (b.x2 - b.x1) * sx, (b.y2 - b.y1) * sy);
      const label = b.id === null ? "face" : "id " + b.id;
      g.fillStyle = g.strokeStyle;
      const fontPx = parseInt(g.font, 10);
      const ty = b.y1 * sy - 4 >= fontPx ? b.y1 * sy - 4 : b.y1 * sy + fontPx + 2;  // inside the box at the top edge
      g.fillText(label, b.x1 * sx + 3, ty);
    }
    state.frames += 1;
    cam.dataset.frames = String(state.frames);
    cam.dataset.boxes = String((m.boxes || []).length);
    cam.dataset.index = String(m.index);
    const now = performance.now();
    state.arrivals.push(now);
    while (state.arrivals.length && now - state.arrivals[0] > 2000) state.arrivals.shift();
    $("fps").textContent = (state.arrivals.length / 2).toFixed(1) + " fps";
  }

  // -- 2 attention ------------------------------------------------------------------------------------------------
  function caption(m) {
    const cue = m.cue ? `, decided by the ${m.cue}` : "";
    return `utterance ${m.utterance_id}: ${m.label} ${pct(m.confidence)}${cue}${m.final ? " (final)" : ""}`;
  }
  function showAttention(m) {
    const img = $("attention");
    if (isJpeg(m.jpeg)) { img.src = m.jpeg; img.hidden = false; $("attention-caption").textContent = caption(m); }
    else { img.hidden = true; $("attention-caption").textContent = caption(m) + " · this estimator gives no saliency map"; }
  }

  // -- 5 face and pose sized by weight ---------------------------------------------------------------------------------
  const LIMBS = [[1, 2], [2, 3], [3, 4], [1, 5], [5, 6], [6, 7], [1, 8], [8, 9], [9, 10], [1, 11], [11, 12], [12, 13],
                 [1, 0], [0, 14], [14, 16], [0, 15], [15, 17]];
  function drawPose(pose) {
    const c = $("input-pose"), g = c.getContext("2d");
    g.fillStyle = "#000"; g.fillRect(0, 0, c.width, c.height);
    if (!Array.isArray(pose) || pose.length !== 54) { c.dataset.joints = "0"; return; }
    const pts = [];
    for (let j = 0; j < 18; j++) pts.push({ x: pose[3 * j], y: pose[3 * j + 1], ok: pose[3 * j + 2] > 0 });
    const vis = pts.filter((p) => p.ok);
    c.dataset.joints = String(vis.length);
    if (!vis.length) return;
    const xs = vis.map((p) => p.x), ys = vis.map((p) => p.y);
    const x0 = Math.min(...xs), x1 = Math.max(...xs), y0 = Math.min(...ys), y1 = Math.max(...ys);
    const span = Math.max(x1 - x0, y1 - y0, 1e-3), pad = 0.1 * c.width, s = (c.width - 2 * pad) / span;
    const px = (p) => [pad + (p.x - (x0 + x1) / 2) * s + (c.width - 2 * pad) / 2, pad + (p.y - (y0 + y1) / 2) * s + (c.height - 2 * pad) / 2];
    g.strokeStyle = "#9ecbff"; g.lineWidth = Math.max(2, c.width / 50);
    for (const [a, b] of LIMBS) {
      if (!pts[a].ok || !pts[b].ok) continue;
      const [ax, ay] = px(pts[a]), [bx, by] = px(pts[b]);
      g.beginPath(); g.moveTo(ax, ay); g.lineTo(bx, by); g.stroke();
    }
    g.fillStyle = "#ffd34d";
    for (const p of vis) { const [x, y] = px(p); g.beginPath(); g.arc(x, y, g.lineWidth, 0, 2 * Math.PI); g.fill(); }
  }
  let lastInputs = null;
  function showInputs(m) {
    lastInputs = m;
    const w = Array.isArray(m.weights) ? m.weights : null;
    const wf = w ? w[0] : 0.5, wp = w ? w[1] : 0.5;
    // the two pictures share the panel's width in proportion to their weights
    const box = $("panel-inputs").querySelector(".inputs");
    const avail = Math.max(120, Math.min(box.clientWidth - 16, 520));
    const size = (x) => Math.max(16, Math.round(avail * x));
    const face = $("input-face"), pose = $("input-pose");
    face.style.width = face.style.height = size(wf) + "px";
    pose.style.width = pose.style.height = size(wp) + "px";
    if (pose.width !== size(wp)) pose.width = pose.height = size(wp);
    face.dataset.weight = String(wf); pose.dataset.weight = String(wp);
    if (isJpeg(m.crop)) { face.src = m.crop; face.hidden = false; }
    $("w-face").textContent = w ? "face " + pct(wf) : "face";
    $("w-pose").textContent = w ? "pose " + pct(wp) : "pose";
    $("inputs-caption").textContent = w ? caption(m) : caption(m) + " · this estimator gives no modality weights";
    if (m.pose) state.pose = m.pose;
    drawPose(state.pose);
  }
  window.addEventListener("resize", () => { if (lastInputs) showInputs(lastInputs); });

  // -- 3 spatial memory -------------------------------------------------------------------------------------------------
  function showMemory(m) {
    for (const side of ["left", "front", "right"]) $("bin-" + side).querySelector(".people").replaceChildren();
    for (const p of m.people || []) {
      const bin = $("bin-" + p.side);
      if (!bin) continue;
      const role = ["speaker", "addressee", "listener"].includes(p.role) ? p.role : "listener";
      const chip = el("span", `person role-${role}` + (p.in_view ? "" : " gone"), `#${p.track_id}`);
      chip.title = `${role}, azimuth ${p.azimuth}°` + (p.in_view ? "" : ", out of view");
      chip.dataset.role = role;
      bin.querySelector(".people").append(chip);
    }
  }

  // -- 4 architecture ---------------------------------------------------------------------------------------------------
  let graph = null;
  function drawGraph(m) {
    graph = m;
    const g = $("graph");
    g.replaceChildren();
    const defs = svg("defs");
    const marker = svg("marker", { id: "arrow", viewBox: "0 0 10 10", refX: 10, refY: 5, markerWidth: 6, markerHeight: 6, orient: "auto" });
    marker.append(svg("path", { d: "M0,0 L10,5 L0,10 z", fill: "#5a6573" }));
    defs.append(marker); g.append(defs);
    const W = 130, H = 30, DX = 180, DY = 44;
    const pos = {};
    let maxRow = 0;
    for (const n of m.nodes) { pos[n.id] = { x: 10 + n.col * DX, y: 10 + n.row * DY }; maxRow = Math.max(maxRow, n.row); }
    const maxCol = Math.max(0, ...m.nodes.map((n) => n.col));
    const vw = 20 + maxCol * DX + W, vh = 50 + (maxRow + 1) * DY;
    g.setAttribute("viewBox", `0 0 ${vw} ${vh}`);  // scale down to the panel's width, never up
    g.setAttribute("preserveAspectRatio", "xMinYMin meet");
    g.style.maxWidth = vw + "px";
    g.setAttribute("height", String(vh));
    for (const e of m.edges) {
      const a = pos[e.source], b = pos[e.target];
      if (!a || !b) continue;
      const forward = b.x > a.x;
      const d = forward
        ? `M${a.x + W},${a.y + H / 2} C${a.x + W + 30},${a.y + H / 2} ${b.x - 30},${b.y + H / 2} ${b.x},${b.y + H / 2}`
        : `M${a.x + W / 2},${a.y + H} C${a.x + W / 2},${a.y + H + 40} ${b.x + W / 2},${b.y + H + 40} ${b.x + W / 2},${b.y + H}`;
      const line = svg("path", { class: forward ? "edge" : "edge back", d });
      const t = svg("title"); t.textContent = e.topics.join(", "); line.append(t);
      g.append(line);
    }
    for (const n of m.nodes) {
      const p = pos[n.id];
      const grp = svg("g", { class: "node", transform: `translate(${p.x},${p.y})` });
      grp.dataset.module = n.id;
      grp.append(svg("rect", { width: W, height: H }));
      const label = svg("text", { x: 8, y: 19 }); label.textContent = n.id; grp.append(label);
      const t = svg("title"); t.textContent = `publishes: ${n.publishes.join(", ") || "-"}\nsubscribes: ${n.subscribes.join(", ") || "-"}`;
      grp.append(t);
      g.append(grp);
    }
    lightGraph();
  }
  function lightGraph() {
    let lit = 0;
    for (const node of document.querySelectorAll("#graph .node")) {
      const on = state.active.has(node.dataset.module);
      node.classList.toggle("lit", on);
      node.classList.toggle("failed", ["crashed", "failed"].includes(state.statuses[node.dataset.module]));
      lit += on ? 1 : 0;
    }
    $("graph").dataset.lit = String(lit);
  }

  // -- log ----------------------------------------------------------------------------------------------------------
  function logText(m) {
    switch (m.kind) {
      case "transcript": return [`heard #${m.utterance_id}`, `“${m.text}”`];
      case "estimate": return [m.final ? `final #${m.utterance_id}` : `estimate #${m.utterance_id}`,
                               `${m.label} ${pct(m.confidence)} — ${m.sentence || ""}`];
      case "decision": return [`decision #${m.utterance_id}`,
                               `addressee ${m.addressee}${m.corrected ? ` (corrected from ${m.estimated})` : ""}, ${m.action}. ${m.reason || ""}`];
      case "label": return [`operator #${m.utterance_id ?? "?"}`, `true addressee ${m.addressee}`];
      default: return [String(m.kind), ""];
    }
  }
  function addLog(m) {
    const list = $("log");
    const stick = list.scrollTop + list.clientHeight >= list.scrollHeight - 4;
    const [kind, text] = logText(m);
    const li = el("li", m.kind);
    li.append(el("span", "kind", kind), el("span", "text", text));
    list.append(li);
    while (list.children.length > 300) list.firstChild.remove();
    if (stick) list.scrollTop = list.scrollHeight;
  }

  // -- operator -------------------------------------------------------------------------------------------------------
  for (const b of document.querySelectorAll("#panel-operator button")) {
    b.addEventListener("click", async () => {
      const status = $("operator-status");
      try {
        const r = await fetch("api/label" + (token ? "?token=" + encodeURIComponent(token) : ""), {
          method: "POST", headers: { "Content-Type": "application/json", "X-Dashboard-Token": token },
          body: JSON.stringify({ addressee: b.dataset.addressee, utterance_id: state.utterance }),
        });
        const body = r.ok ? await r.json() : null;
        status.textContent = body ? `logged ${body.addressee} for utterance ${body.utterance_id ?? "?"}` : `refused: ${r.status}`;
      } catch (err) { status.textContent = "not sent: " + err; }
    });
  }

  // -- plugin panels ------------------------------------------------------------------------------------------------------
  window.dashboard = {
    state,
    definePanel(id, topics, fn) {
      const root = document.getElementById("panel-" + id);
      if (!root) return;
      const panel = {
        el: root, topics,
        q: (sel) => root.querySelector(sel),
        on: (topic, h) => { (panelHandlers[topic] = panelHandlers[topic] || []).push(h); },
      };
      try { fn(panel); } catch (err) { console.error("dashboard panel", id, err); }
    },
  };

  // -- the socket ---------------------------------------------------------------------------------------------------------
  const handlers = {
    frame: showFrame, attention: showAttention, inputs: showInputs, memory: showMemory, graph: drawGraph, log: addLog,
    pose: (m) => { state.pose = m.pose; drawPose(state.pose); },
    controller: (m) => { state.active = new Set(m.active || []); $("ctl-state").textContent = "state: " + m.state; lightGraph(); },
    status: (m) => { state.statuses = m.modules || {}; lightGraph(); },
    utterance: (m) => { state.utterance = m.utterance_id; $("utterance").textContent = `#${m.utterance_id}` + (m.speaking ? " (speaking)" : ""); },
    panel: (m) => { for (const h of panelHandlers[m.topic] || []) { try { h(m.msg); } catch (err) { console.error(err); } } },
  };
  let backoff = 500;
  function connect() {
    const scheme = location.protocol === "https:" ? "wss:" : "ws:";
    const path = location.pathname.replace(/[^/]*$/, "") + "ws";
    const ws = new WebSocket(`${scheme}//${location.host}${path}` + (token ? "?token=" + encodeURIComponent(token) : ""));
    const conn = $("conn");
    ws.onopen = () => {
      $("log").replaceChildren();  // the server sends its whole log again: start afresh rather than twice
      backoff = 500; conn.textContent = "live"; conn.className = "conn on"; conn.dataset.state = "live"; };
    ws.onmessage = (ev) => {
      let m;
      try { m = JSON.parse(ev.data); } catch (err) { return; }
      const h = handlers[m.type];
      if (h) { try { h(m); } catch (err) { console.error("dashboard", m.type, err); } }
    };
    ws.onclose = () => {
      conn.textContent = "reconnecting…"; conn.className = "conn off"; conn.dataset.state = "reconnecting";
      setTimeout(connect, backoff);
      backoff = Math.min(5000, backoff * 2);
    };
  }
  connect();
})();
