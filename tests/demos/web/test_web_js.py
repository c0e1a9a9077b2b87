"""The page's JavaScript step (static/sim.js, run with node) agrees with `core.step` over
random rollouts with contacts: whole float64 rollouts to 1e-7, each float32 step to 1e-5
(the server replays with core.step in float32; the page only predicts with sim.js)."""

from __future__ import annotations

import json
import shutil
import subprocess

import jax
import jax.numpy as jnp
import numpy as np
from _webtools import unavailable

from mixreplay.demos.web.app import STATIC
from mixreplay.demos.web.game import key_action, state_json
from mixreplay.env import core
from mixreplay.env.core import EnvParams

RUNNER = """
const sim = require(process.argv[1]);
const input = JSON.parse(require("fs").readFileSync(0, "utf8"));
const out = input.rollouts.map(({state, codes}) => {
  let s = state; const states = [];
  for (const c of codes) { const r = sim.step(s, sim.keyAction(c), input.params);
    s = r.state; states.push([s.agent, s.vel, r.reward, r.terminated, r.truncated]); }
  return states;
});
process.stdout.write(JSON.stringify(out));
"""


def run_js(params, rollouts):
    node = shutil.which("node") or shutil.which("nodejs")
    if node is None:
        unavailable("node", "apt-get install nodejs")
    res = subprocess.run([node, "-e", RUNNER, str(STATIC / "sim.js")],
                         input=json.dumps({"params": params.to_dict(), "rollouts": rollouts}),
                         capture_output=True, text=True, timeout=60, check=True)
    return json.loads(res.stdout)


def rollouts(dtype, n=12, steps=25, seed=0):
    """Random layouts and held-key codes (kept a few steps), stepped with core.step."""
    params = EnvParams()
    rng = np.random.default_rng(seed)
    step = jax.jit(lambda st, a: core.step(None, st, a, params))
    out = []
    for _ in range(n):
        _, st = core.reset_to_seed(int(rng.integers(0, 2**31 - 1)), params)
        st = jax.tree.map(lambda x: x.astype(dtype) if x.dtype.kind == "f" else x, st)
        codes, code = [], 0
        for t in range(steps):
            if t % 4 == 0:
                code = int(rng.choice([0, 1, 2, 4, 8, 5, 6, 9, 10]))
            codes.append(code)
        states = [st]
        for c in codes:
            _, st, r, te, tr, _ = step(st, jnp.asarray(key_action(c), dtype))
            states.append((st, float(r), bool(te), bool(tr)))
        out.append((codes, states))
    return params, out


def contact(st, params):
    d = np.linalg.norm(np.asarray(st.obstacle_pos) - np.asarray(st.agent_pos), axis=1)
    return bool(np.any(d < params.agent_radius + params.obstacle_radius))


def test_whole_rollouts_agree_in_float64():
    with jax.enable_x64(True):
        params, runs = rollouts(jnp.float64)
    js = run_js(params, [{"state": state_json(s[0]), "codes": c} for c, s in runs])
    contacts = 0
    for (_codes, states), got in zip(runs, js, strict=True):
        for (st, r, te, tr), (pos, vel, jr, jte, jtr) in zip(states[1:], got, strict=True):
            np.testing.assert_allclose(pos, np.asarray(st.agent_pos), atol=1e-7)
            np.testing.assert_allclose(vel, np.asarray(st.agent_vel), atol=1e-7)
            assert abs(jr - r) < 1e-7 and (jte, jtr) == (te, tr)
            contacts += contact(st, params)
    assert contacts > 10, "the rollouts must include contacts with obstacles"


def test_each_float32_step_agrees():
    params, runs = rollouts(jnp.float32, seed=1)
    singles, expected = [], []
    for codes, states in runs:
        for t, c in enumerate(codes):
            before = states[0] if t == 0 else states[t][0]
            singles.append({"state": state_json(before), "codes": [c]})
            expected.append(states[t + 1])
    js = run_js(params, singles)
    contacts = 0
    for (st, r, te, tr), [(pos, vel, jr, jte, jtr)] in zip(expected, js, strict=True):
        np.testing.assert_allclose(pos, np.asarray(st.agent_pos), atol=1e-5)
        np.testing.assert_allclose(vel, np.asarray(st.agent_vel), atol=1e-5)
        assert abs(jr - r) < 1e-5 and (jte, jtr) == (te, tr)
        contacts += contact(st, params)
    assert contacts > 10
