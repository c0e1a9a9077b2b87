// The page of `mixreplay serve`: join, then play ObstacleNav on a canvas at the server's
// fixed rate. Key codes go to the server in batches (one request in flight at a time);
// the server replays them through the canonical step and its state is what is drawn once
// it answers (the local step in sim.js only predicts the steps still unanswered).
(function () {
  "use strict";
  const Sim = window.MixSim;
  const COLORS = {
    background: "rgb(242,240,232)", agent: "rgb(230,180,20)", agentEdge: "rgb(120,90,0)",
    obstacle: "rgb(0,0,0)", goal: "rgb(215,40,40)", success: "rgb(215,40,40)",
    panelBg: "rgb(34,36,44)", panelFg: "rgb(230,230,230)", panelDim: "rgb(150,155,170)",
    bar: "rgb(90,190,110)",
  };
  const VIEW = 1.2; // half-width of the world square shown, as env/render.py
  const DIRECTION_KEYS = {
    ArrowLeft: Sim.KEY_LEFT, a: Sim.KEY_LEFT, A: Sim.KEY_LEFT,
    ArrowRight: Sim.KEY_RIGHT, d: Sim.KEY_RIGHT, D: Sim.KEY_RIGHT,
    ArrowUp: Sim.KEY_UP, w: Sim.KEY_UP, W: Sim.KEY_UP,
    ArrowDown: Sim.KEY_DOWN, s: Sim.KEY_DOWN, S: Sim.KEY_DOWN,
  };
  const KEY_HELP = [
    ["arrows / WASD", "move (hold; two for a diagonal)"],
    ["Space", "pause / resume"],
    ["R", "restart this episode (not saved)"],
    ["Backspace", "discard the last saved episode"],
  ];
  const START_PROMPT = "press an arrow key to start";

  const g = {
    cfg: null, token: null, progress: null, ep: null, local: null, acked: 0,
    pending: [], held: new Set(), started: false, paused: false, ended: false,
    loading: false, queued: 0, saved: [], message: "", lastStep: 0, sent: [],
  };
  window.mixreplay = g; // read by the browser tests

  async function api(method, path, body) {
    const headers = { "Content-Type": "application/json" };
    if (g.token) headers.Authorization = "Bearer " + g.token;
    const res = await fetch(path, { method, headers, body: body === undefined ? undefined : JSON.stringify(body) });
    let data = {};
    try { data = await res.json(); } catch (e) { data = { error: "bad_response", detail: String(e) }; }
    if (!res.ok) { const err = new Error(data.detail || res.statusText); err.status = res.status; err.data = data; throw err; }
    return data;
  }

  function enqueue(fn) {
    g.queued++;
    return new Promise((resolve) => {
      const run = async () => {
        try { await fn(); } catch (e) { g.message = "error: " + e.message; }
        g.queued--; resolve(); flush();
      };
      (g.chain = (g.chain || Promise.resolve()).then(run));
    });
  }

  function heldCode() {
    let code = 0;
    for (const bit of g.held) code |= bit;
    return code;
  }

  function setEpisode(ep) {
    g.ep = ep; g.local = ep.state; g.acked = ep.steps; g.pending = []; g.ended = false;
    g.loading = false;
    g.started = g.held.size > 0; // keys held across a saved episode start the next one
    if (g.started) g.lastStep = performance.now() - 1000 / g.cfg.fps;
  }

  function newEpisode() {
    g.loading = true;
    enqueue(async () => { setEpisode(await api("POST", "/api/episodes", {})); });
  }

  function resimulate(state, codes) {
    let s = state;
    for (const c of codes) s = Sim.step(s, Sim.keyAction(c), g.cfg.params).state;
    return s;
  }

  function flush() {
    if (g.queued > 0 || !g.pending.length || !g.ep || g.loading) return;
    const ep = g.ep, batch = g.pending; g.pending = [];
    enqueue(async () => {
      const body = { layout_seed: ep.layout_seed, params_digest: g.cfg.params_digest, start: g.acked, keys: batch };
      let res;
      try {
        res = await api("POST", `/api/episodes/${ep.episode}/keys`, body);
      } catch (e) {
        if (e.data && e.data.error === "too_long" && e.data.ends_after > 0) {
          g.pending = batch.slice(0, e.data.ends_after); // the server's episode ends sooner
          return;
        }
        if (e.status === 429) { g.pending = batch.concat(g.pending); await new Promise((r) => setTimeout(r, 200)); return; }
        throw e;
      }
      g.sent.push({ episode: ep.episode, start: body.start, keys: batch });
      g.acked = res.steps;
      if (res.done) {
        g.progress = res.progress; g.saved.push(ep.episode); g.pending = [];
        g.message = `saved: ${res.success ? "reached the goal" : "time up"} in ${res.steps} steps`;
        newEpisode();
      } else {
        g.local = resimulate(res.state, g.pending);
        if (g.ended && !g.pending.length) g.ended = false; // the server plays on: so do we
      }
    });
  }

  function tick(now) {
    if (!g.ep || g.loading || g.paused || !g.started || g.ended) return;
    if (g.local.time >= g.ep.max_steps) return;
    const period = 1000 / g.cfg.fps;
    if (now - g.lastStep < period) return;
    g.lastStep = now - g.lastStep > 3 * period ? now : g.lastStep + period;
    if (g.message === START_PROMPT) g.message = "";
    const code = heldCode();
    const r = Sim.step(g.local, Sim.keyAction(code), g.cfg.params);
    g.local = r.state; g.pending.push(code);
    if (r.terminated || r.truncated) g.ended = true;
    flush();
  }

  function restart() {
    if (!g.ep) return;
    const ep = g.ep, dropped = g.acked + g.pending.length;
    g.loading = true; g.pending = [];
    enqueue(async () => {
      setEpisode(await api("POST", `/api/episodes/${ep.episode}/restart`, {}));
      g.started = false; g.message = `restarted: ${dropped} steps dropped`;
    });
  }

  function discardLast() {
    enqueue(async () => {
      const id = g.saved[g.saved.length - 1];
      if (id === undefined) { g.message = "nothing to discard"; return; }
      const res = await api("POST", `/api/episodes/${id}/discard`, {});
      g.saved.pop(); g.progress = res.progress;
      g.message = `discarded episode ${id} (${res.steps} steps)`;
    });
  }

  function onKeyDown(ev) {
    if (!g.ep && !g.loading) return;
    const bit = DIRECTION_KEYS[ev.key];
    if (bit !== undefined) {
      ev.preventDefault();
      g.held.add(bit);
      if (!g.started && !g.paused && !g.loading) { g.started = true; g.lastStep = performance.now() - 1000 / g.cfg.fps; tick(performance.now()); }
    } else if (ev.key === " ") { ev.preventDefault(); if (!ev.repeat) { g.paused = !g.paused; g.message = g.paused ? "paused: Space to resume" : ""; } }
    else if (ev.key === "r" || ev.key === "R") { if (!ev.repeat) restart(); }
    else if (ev.key === "Backspace") { ev.preventDefault(); if (!ev.repeat) discardLast(); }
  }

  function onKeyUp(ev) {
    const bit = DIRECTION_KEYS[ev.key];
    if (bit !== undefined) g.held.delete(bit);
  }

  // -- drawing (as env/render.py and demos/recorder.py)

  function toScreen(xy, size) {
    const scale = size / (2 * VIEW);
    return [(xy[0] + VIEW) * scale, (VIEW - xy[1]) * scale];
  }
  function radius(r, size) { return Math.max(1, Math.round(r * size / (2 * VIEW))); }
  function disk(ctx, c, r, fill, stroke) {
    ctx.beginPath(); ctx.arc(c[0], c[1], r, 0, 2 * Math.PI);
    if (fill) { ctx.fillStyle = fill; ctx.fill(); }
    if (stroke) { ctx.lineWidth = 1; ctx.strokeStyle = stroke; ctx.stroke(); }
  }

  function draw() {
    const canvas = document.getElementById("screen");
    const ctx = canvas.getContext("2d");
    const w = canvas.width, h = canvas.height, side = Math.min(h, Math.floor(w * 2 / 3));
    const p = g.cfg.params;
    ctx.fillStyle = COLORS.background; ctx.fillRect(0, 0, side, side);
    if (g.local) {
      const s = g.local;
      const goal = toScreen(s.goal, side);
      disk(ctx, goal, radius(p.agent_radius + p.goal_radius, side), null, COLORS.success);
      for (const o of s.obstacles) disk(ctx, toScreen(o, side), radius(p.obstacle_radius, side), COLORS.obstacle);
      disk(ctx, goal, radius(p.goal_radius, side), COLORS.goal);
      const agent = toScreen(s.agent, side);
      disk(ctx, agent, radius(p.agent_radius, side), COLORS.agent, COLORS.agentEdge);
    }
    ctx.fillStyle = COLORS.panelBg; ctx.fillRect(side, 0, w - side, h);
    const big = Math.max(12, Math.floor(side / 24)), small = Math.max(10, Math.floor(side / 42));
    const x = side + Math.floor(side / 30) + 4;
    let y = Math.floor(side / 30) + 4;
    ctx.textBaseline = "top";
    function text(str, size, color) {
      ctx.font = `${size}px system-ui, sans-serif`; ctx.fillStyle = color || COLORS.panelFg;
      ctx.fillText(str, x, y); y += Math.round(size * 1.35);
    }
    const pr = g.progress || { episodes: 0, transitions: 0, successes: 0, all_transitions: 0, target: 1 };
    const steps = g.local ? g.local.time : 0;
    text(`operator: ${pr.operator || ""}`, big);
    text(`episode ${pr.episodes + 1}   step ${steps}/${p.max_steps}`, big);
    text(`successes: ${pr.successes} / ${pr.episodes}`, small);
    text(`your transitions: ${pr.transitions}`, small);
    y += Math.round(big / 3);
    text(`all players: ${pr.all_transitions} / ${pr.target}`, small);
    const barW = w - x - (x - side), barH = Math.max(8, Math.round(big / 2));
    ctx.strokeStyle = COLORS.panelDim; ctx.lineWidth = 1; ctx.strokeRect(x + 0.5, y + 0.5, barW, barH);
    const frac = Math.min(1, pr.all_transitions / Math.max(pr.target, 1));
    if (frac > 0) { ctx.fillStyle = COLORS.bar; ctx.fillRect(x + 1, y + 1, Math.max(1, (barW - 2) * frac), barH - 2); }
    y += barH + Math.round(big / 2);
    if (g.paused) text("PAUSED", big, COLORS.bar);
    if (g.message) text(g.message, small, COLORS.panelDim);
    y += Math.round(big / 2);
    for (const [key, what] of KEY_HELP) { text(key, small, COLORS.panelFg); text("   " + what, small, COLORS.panelDim); }
  }

  function frame(now) {
    tick(now);
    draw();
    requestAnimationFrame(frame);
  }

  async function startPlaying() {
    document.getElementById("join").hidden = true;
    document.getElementById("play").hidden = false;
    const canvas = document.getElementById("screen");
    canvas.focus();
    window.addEventListener("keydown", onKeyDown);
    window.addEventListener("keyup", onKeyUp);
    window.addEventListener("blur", () => g.held.clear()); // releases are lost unfocused
    g.message = START_PROMPT;
    newEpisode();
    // timers keep the fixed rate even where animation frames are throttled
    setInterval(() => tick(performance.now()), Math.max(4, 250 / g.cfg.fps));
    requestAnimationFrame(frame);
  }

  async function main() {
    g.cfg = await api("GET", "/api/config");
    document.getElementById("consent-text").textContent = g.cfg.consent;
    const saved = window.localStorage.getItem("mixreplay-token");
    if (saved) {
      g.token = saved;
      try { g.progress = (await api("GET", "/api/me")).progress; return startPlaying(); } catch (e) {
        g.token = null; window.localStorage.removeItem("mixreplay-token");
      }
    }
    document.getElementById("join-form").addEventListener("submit", async (ev) => {
      ev.preventDefault();
      const err = document.getElementById("join-error");
      err.textContent = "";
      try {
        const res = await api("POST", "/api/join", {
          name: document.getElementById("name").value,
          consent: document.getElementById("consent").checked,
        });
        g.token = res.token; g.progress = res.progress;
        window.localStorage.setItem("mixreplay-token", res.token);
        startPlaying();
      } catch (e) { err.textContent = e.message; }
    });
  }
  main();
})();
