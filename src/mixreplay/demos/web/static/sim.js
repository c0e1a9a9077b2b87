// A JavaScript port of ObstacleNav's step (mixreplay.env.core.step, via its plain-Python
// twin env.gym_env.host_step), used only to draw the agent smoothly between server
// answers. The server replays every key through the canonical step and its answer is what
// counts; tests run this file with node against core.step over random rollouts.
(function (root) {
  "use strict";
  const KEY_LEFT = 1, KEY_RIGHT = 2, KEY_DOWN = 4, KEY_UP = 8;

  function keyAction(code) {
    const ax = ((code & KEY_RIGHT) ? 1 : 0) - ((code & KEY_LEFT) ? 1 : 0);
    const ay = ((code & KEY_UP) ? 1 : 0) - ((code & KEY_DOWN) ? 1 : 0);
    return [ax === 0 && ay === 0 ? 1 : 0, ax < 0 ? 1 : 0, ax > 0 ? 1 : 0, ay < 0 ? 1 : 0,
      ay > 0 ? 1 : 0];
  }

  function log1p(x) { return Math.log1p(x); }

  // state: {agent: [x, y], vel: [vx, vy], goal: [x, y], obstacles: [[x, y], ...], time}
  // returns {state, reward, terminated, truncated}
  function step(state, action, p) {
    const a = action.map((x) => Math.min(Math.max(x, 0), 1));
    let fx = p.sensitivity * (a[2] - a[1]);
    let fy = p.sensitivity * (a[4] - a[3]);
    let [px, py] = state.agent;
    const dMin = p.agent_radius + p.obstacle_radius;
    const k = p.contact_margin;
    for (const [ox, oy] of state.obstacles) {
      const dx = px - ox, dy = py - oy;
      const d = Math.sqrt(dx * dx + dy * dy);
      const z = -(d - dMin) / k;
      const pen = k * (z > 0 ? z + log1p(Math.exp(-z)) : log1p(Math.exp(z)));
      if (d < 1e-12) {
        fx += p.contact_force * pen;
      } else {
        fx += p.contact_force * dx / d * pen;
        fy += p.contact_force * dy / d * pen;
      }
    }
    const scale = p.dt / p.agent_mass;
    const keep = 1 - p.damping;
    const vx = state.vel[0] * keep + fx * scale;
    const vy = state.vel[1] * keep + fy * scale;
    px += vx * p.dt;
    py += vy * p.dt;
    const dist = Math.hypot(px - state.goal[0], py - state.goal[1]);
    const time = state.time + 1;
    const terminated = dist < p.agent_radius + p.goal_radius;
    return {
      state: { agent: [px, py], vel: [vx, vy], goal: state.goal, obstacles: state.obstacles, time },
      reward: -dist,
      terminated,
      truncated: !terminated && time >= p.max_steps,
    };
  }

  const api = { KEY_LEFT, KEY_RIGHT, KEY_DOWN, KEY_UP, keyAction, step };
  if (typeof module !== "undefined" && module.exports) module.exports = api;
  else root.MixSim = api;
})(typeof self !== "undefined" ? self : this);
