"""model.to_env(): a Gymnasium environment that passes Gymnasium's own checker and simulates P faithfully."""

from __future__ import annotations

import numpy as np
import pytest
from support.paths import EXAMPLES, ROOT

gym = pytest.importorskip("gymnasium", reason="gymnasium is not installed (pip install 'mdpdsl[gym]')")
from gymnasium.utils.env_checker import check_env  # noqa: E402

import mdpdsl  # noqa: E402

COIN = """
mdp coins
discount 0.9
state n : 0..3 init 0..1
state lucky : bool init false
action flip when n < 3 : 0.3 : n' = n + 1, lucky' = true | 0.7 : n' = n + 1
action skip when n < 2 : n' = n + 2
reward win : 5 when lucky on flip
reward cost : -1
terminal when n == 3
"""


@pytest.fixture(scope="module")
def rover():
    return mdpdsl.compile_file(EXAMPLES / "rover_visit.mdp")


@pytest.fixture(scope="module")
def coins():
    return mdpdsl.compile(COIN)


@pytest.mark.parametrize("which", ["rover", "coins"])
def test_check_env_passes(which, rover, coins):
    model = rover if which == "rover" else coins
    # invalid_action="noop": the checker steps with unmasked random actions.
    env = model.to_env(invalid_action="noop", max_episode_steps=50, render_mode="ansi")
    check_env(env, skip_render_check=True)  # without a spec the checker cannot re-make it per render mode
    made = gym.make("mdpdsl.gym_env:mdpdsl/Mdp-v0", model=model, invalid_action="noop", render_mode="ansi")
    check_env(made.unwrapped, skip_render_check=False)
    check_env(model.to_env(max_episode_steps=5) if which == "rover" else model.to_env(invalid_action="noop"),
              skip_render_check=True)


def test_spaces_reset_and_mask(rover):
    env = rover.to_env()
    assert env.observation_space == gym.spaces.Discrete(rover.n_states)
    assert env.action_space == gym.spaces.Discrete(rover.n_actions)
    assert env.discount == rover.discount
    obs, info = env.reset(seed=123)
    assert obs in set(rover.init_index.tolist())
    assert info["action_mask"].dtype == np.int8 and info["action_mask"].tolist() == rover.mask[obs].astype(int).tolist()
    assert info["state"] == rover.state(obs)
    # Same seed, same start; the starts cover the initial support uniformly-ish.
    assert env.reset(seed=123)[0] == obs
    starts = {int(env.reset(seed=s)[0]) for s in range(400)}
    assert starts <= set(rover.init_index.tolist()) and len(starts) > 90


def test_episode_follows_the_model(rover):
    env = rover.to_env()
    obs, info = env.reset(seed=1, options={"state": "x=9,y=1,t=1"})
    assert rover.state(obs)["x"] == 9
    total, steps = 0.0, 0
    terminated = truncated = False
    while not (terminated or truncated):
        a = rover.action_names.index("up")
        s = obs
        obs, r, terminated, truncated, info = env.step(a)
        assert r == rover.R[s, a]
        assert rover.P[[s * rover.n_actions + a]].toarray()[0, obs] == 1.0
        total += r
        steps += 1
    assert terminated and not truncated and rover.terminal[obs]
    assert info["action_mask"].sum() == 0
    assert steps <= 20
    with pytest.raises(mdpdsl.MdpdslError):
        env.step(0)  # after the episode ended


def test_transition_frequencies(coins):
    env = coins.to_env()
    env.reset(seed=7)
    flip = coins.action_names.index("flip")
    hits, n = 0, 4000
    for _ in range(n):
        env.reset(options={"state": {"n": 0, "lucky": False}})
        obs, *_ = env.step(flip)
        hits += coins.state(obs)["lucky"]
    assert abs(hits / n - 0.3) < 0.03


def test_invalid_actions(coins):
    env = coins.to_env()
    env.reset(seed=0, options={"state": {"n": 2, "lucky": False}})
    skip = coins.action_names.index("skip")
    assert env.action_mask().tolist() == [1, 0]
    with pytest.raises(mdpdsl.MdpdslError) as exc:
        env.step(skip)
    assert "not available" in exc.value.diagnostics[0].message
    with pytest.raises(mdpdsl.MdpdslError):
        env.step(7)
    noop = coins.to_env(invalid_action="noop", invalid_reward=-10)
    s0, _ = noop.reset(options={"state": {"n": 2, "lucky": False}})
    s1, r, term, trunc, _ = noop.step(skip)
    assert (s1, r, term, trunc) == (s0, -10.0, False, False)
    with pytest.raises(mdpdsl.MdpdslError):
        coins.to_env(invalid_action="ignore")
    with pytest.raises(mdpdsl.MdpdslError):
        coins.to_env().step(0)  # before reset


def test_truncation_and_render(rover):
    env = rover.to_env(max_episode_steps=3, render_mode="ansi")
    env.reset(seed=0, options={"state": "x=1,y=1,t=1"})
    out = [env.step(0) for _ in range(3)]
    assert [o[3] for o in out] == [False, False, True] and not any(o[2] for o in out)
    assert env.render().startswith("x=1,y=4,t=4")


def test_masked_random_rollouts_match_policy_evaluation(coins):
    """Mean discounted return of masked uniform-random play ≈ the exact value of that policy."""
    S, A = coins.n_states, coins.n_actions
    pi = coins.mask / np.maximum(coins.mask.sum(axis=1, keepdims=True), 1)
    P = coins.P.toarray().reshape(S, A, S)
    Ppi = np.einsum("sa,sat->st", pi, P)
    rpi = (pi * coins.R).sum(axis=1)
    V = np.linalg.solve(np.eye(S) - coins.discount * Ppi, rpi)
    exact = float(coins.initial @ V)
    env = coins.to_env()
    env.reset(seed=3)
    rets = []
    for _ in range(3000):
        obs, info = env.reset()
        g, disc, done = 0.0, 1.0, False
        while not done:
            a = env.action_space.sample(mask=info["action_mask"])
            obs, r, term, trunc, info = env.step(a)
            g += disc * r
            disc *= coins.discount
            done = term or trunc
        rets.append(g)
    assert abs(np.mean(rets) - exact) < 4 * np.std(rets) / np.sqrt(len(rets)) + 1e-9


@pytest.mark.parametrize("env_id", ["mdpdsl/Mdp-v0", "mdpdsl.gym_env:mdpdsl/Mdp-v0"])
def test_registered_with_gymnasium_make(env_id):
    env = gym.make(env_id, path=str(EXAMPLES / "rover_visit.mdp"), params={"N": 6, "T": 12},
                   max_episode_steps=7)
    assert env.spec is not None and env.spec.id == "mdpdsl/Mdp-v0"
    obs, info = env.reset(seed=3)
    steps, truncated, terminated = 0, False, False
    while not (terminated or truncated):
        obs, reward, terminated, truncated, info = env.step(int(info["action_mask"].argmax()))
        steps += 1
    assert steps <= 7 and env.unwrapped.model.n_states == 6 * 6 * 13 * 8
    check_env(env.unwrapped, skip_render_check=True)


def test_make_env_needs_exactly_one_model_source():
    from mdpdsl.gym_env import make_env

    with pytest.raises(mdpdsl.MdpdslError, match="either a compiled model or a model path"):
        make_env()


def run_python(code: str):
    import subprocess
    import sys

    return subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120,
                          cwd=ROOT)


def test_import_mdpdsl_registers_the_id_without_importing_gymnasium():
    r = run_python(
        "import sys, mdpdsl\n"
        "assert 'gymnasium' not in sys.modules, 'import mdpdsl imported gymnasium'\n"
        "import gymnasium\n"
        "env = gymnasium.make('mdpdsl/Mdp-v0', path='examples/puterman.mdp', max_episode_steps=5)\n"
        "print(env.spec.id, type(env.unwrapped).__name__)\n")
    assert r.returncode == 0, r.stderr
    assert r.stdout.split() == ["mdpdsl/Mdp-v0", "MdpEnv"]
    # Gymnasium imported first, mdpdsl second: registered at once.
    r = run_python("import gymnasium, mdpdsl\nprint('mdpdsl/Mdp-v0' in gymnasium.registry)")
    assert r.returncode == 0 and r.stdout.strip() == "True", r.stderr
    # Without mdpdsl imported, the module prefix does it (documented too).
    r = run_python("import gymnasium\nenv = gymnasium.make('mdpdsl.gym_env:mdpdsl/Mdp-v0', path='examples/puterman.mdp')\n"
                   "print(env.spec.id)")
    assert r.returncode == 0 and r.stdout.strip() == "mdpdsl/Mdp-v0", r.stderr


def test_import_mdpdsl_without_gymnasium_installed():
    r = run_python(
        "import sys, importlib.abc\n"
        "class Hide(importlib.abc.MetaPathFinder):\n"
        "    def find_spec(self, name, path=None, target=None):\n"
        "        if name.split('.')[0] == 'gymnasium':\n"
        "            raise ModuleNotFoundError(\"No module named 'gymnasium'\", name='gymnasium')\n"
        "sys.meta_path.insert(0, Hide())\n"
        "import mdpdsl\n"
        "m = mdpdsl.compile_file('examples/puterman.mdp')\n"
        "try:\n"
        "    import gymnasium\n"
        "except ModuleNotFoundError as exc:\n"
        "    print('missing', exc.name)\n"
        "try:\n"
        "    m.to_env()\n"
        "except ImportError as exc:\n"
        "    print('hint', 'mdpdsl[gym]' in str(exc))\n")
    assert r.returncode == 0, r.stderr
    assert r.stdout.split() == ["missing", "gymnasium", "hint", "True"]


@pytest.mark.parametrize("form", ["components", "dict"])
def test_factored_observations_pass_check_env(form, rover):
    env = rover.to_env(observation=form, invalid_action="noop", max_episode_steps=30)
    check_env(env, skip_render_check=True)
    made = gym.make("mdpdsl/Mdp-v0", model=rover, observation=form, invalid_action="noop", render_mode="ansi")
    check_env(made.unwrapped, skip_render_check=False)
    obs, info = env.reset(seed=5)
    assert env.observation_space.contains(obs)
    # The observation is the state's values: ranges as values, bools as 0/1.
    values = obs if form == "components" else [obs[n] for n in rover.codec.names]
    assert [int(v) for v in values] == [int(info["state"][n]) for n in rover.codec.names]
    if form == "components":
        assert env.observation_space.nvec.tolist() == [c.size for c in rover.codec.components]
        assert env.observation_space.start.tolist()[:3] == [1, 1, 1]  # x, y, t start at 1


def test_enum_components_are_ordinals():
    m = mdpdsl.compile_file(EXAMPLES / "puterman.mdp")
    env = m.to_env(observation="components")
    obs, info = env.reset(seed=0, options={"state": "s=s2"})
    assert obs.tolist() == [1] and info["state"] == {"s": "s2"}
    with pytest.raises(mdpdsl.MdpdslError, match="observation must be one of index, components, dict"):
        m.to_env(observation="pixels")


def test_action_masks_match_the_mask_along_an_episode(rover):
    env = rover.to_env(observation="components", max_episode_steps=40)
    obs, info = env.reset(seed=11)
    done = False
    while not done:
        masks = env.action_masks()
        assert masks.dtype == np.bool_ and masks.tolist() == info["action_mask"].astype(bool).tolist()
        s = rover.state_index(info["state"], use_init_defaults=False)
        assert masks.tolist() == rover.mask[s].tolist()
        obs, _r, terminated, truncated, info = env.step(int(np.flatnonzero(masks)[0]))
        done = terminated or truncated
    with pytest.raises(mdpdsl.MdpdslError):
        rover.to_env().action_masks()  # before reset
