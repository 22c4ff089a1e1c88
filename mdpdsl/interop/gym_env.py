"""A Gymnasium environment that simulates a :class:`~mdpdsl.model.CompiledModel`.

Needs the ``gym`` extra (``pip install 'mdpdsl[gym]'``).  Create it with
:meth:`CompiledModel.to_env`::

    env = mdpdsl.compile_file("examples/rover_visit.mdp").to_env()
    obs, info = env.reset(seed=0)
    obs, reward, terminated, truncated, info = env.step(int(info["action_mask"].argmax()))

Observations are, by ``observation=``:

``"index"`` (default)
    the state index, ``Discrete(S)`` (decode it with ``env.model.state(obs)``
    or read ``info["state"]``);
``"components"``
    one entry per state component, ``MultiDiscrete`` (a range ``lo..hi`` as
    its value, with ``start=lo``; a bool as 0/1; an enum as its 0-based
    ordinal) -- the factored form a neural policy can use;
``"dict"``
    the same values by component name, a ``Dict`` of ``Discrete`` spaces.

Actions are action indices (``Discrete(A)``, names in
``env.model.action_names``).  Every ``info`` carries ``action_mask`` (``int8``
of shape ``(A,)``, 1 = available), the convention of Gymnasium's masked
sampling (``env.action_space.sample(mask=info["action_mask"])``), and
:meth:`MdpEnv.action_masks` returns the same as booleans, the method
sb3-contrib's ``MaskablePPO`` calls.  The reward of a step
is ``R(s, a)`` of the state it is taken from, undiscounted; the model's γ is
``env.discount``.  An episode *terminates* on entering a terminal state and is
*truncated* after ``max_episode_steps`` steps, if given.

The environment is also registered with Gymnasium as ``mdpdsl/Mdp-v0``, built
from a model file (or a compiled model) by :func:`make_env`::

    import mdpdsl, gymnasium
    env = gymnasium.make("mdpdsl/Mdp-v0", path="examples/rover_visit.mdp",
                         params={"N": 20}, max_episode_steps=200)

``import mdpdsl`` is enough for the id to exist (see
:mod:`mdpdsl.interop.gym_registration`); without importing mdpdsl, the
``mdpdsl.gym_env:`` prefix (``"mdpdsl.gym_env:mdpdsl/Mdp-v0"``) makes Gymnasium
import it.  There ``max_episode_steps`` is Gymnasium's own ``TimeLimit`` wrapper.
"""

from __future__ import annotations

from typing import Any, Optional

import numpy as np

try:
    import gymnasium as gym
    from gymnasium import spaces
except ImportError as exc:  # pragma: no cover - exercised only without the extra
    raise ImportError("mdpdsl's Gymnasium environment needs the 'gym' extra: pip install 'mdpdsl[gym]'") from exc

from ..errors import Diagnostic, MdpdslError
from .gym_registration import ENV_ID, register

__all__ = ["MdpEnv", "make_env", "ENV_ID", "OBSERVATIONS"]

#: The observation forms :class:`MdpEnv` offers.
OBSERVATIONS = ("index", "components", "dict")


class MdpEnv(gym.Env):
    """Gymnasium environment over a compiled model.

    Parameters
    ----------
    model:
        The :class:`~mdpdsl.model.CompiledModel` to simulate.
    max_episode_steps:
        Truncate episodes after this many steps (``None``: only terminal
        states end an episode).
    invalid_action:
        What :meth:`step` does with an action that is not available in the
        current state: ``"raise"`` (default) raises :class:`MdpdslError`
        (``E802``); ``"noop"`` keeps the state and returns ``invalid_reward``.
    invalid_reward:
        Reward of an unavailable action under ``invalid_action="noop"``.
    render_mode:
        ``None`` or ``"ansi"`` (:meth:`render` returns the state as text).
    observation:
        ``"index"`` (``Discrete(S)``), ``"components"`` (``MultiDiscrete``
        over the state components) or ``"dict"`` (``Dict`` by component
        name); see the module docstring.

    Attributes
    ----------
    model:
        The simulated model.
    discount:
        The model's γ (Gymnasium environments do not discount; agents should).
    observation_space, action_space:
        The observations (by ``observation``) and ``Discrete(n_actions)``.
    """

    metadata = {"render_modes": ["ansi"], "render_fps": 4}

    def __init__(self, model, *, max_episode_steps: Optional[int] = None, invalid_action: str = "raise",
                 invalid_reward: float = 0.0, render_mode: Optional[str] = None, observation: str = "index"):
        if invalid_action not in ("raise", "noop"):
            raise MdpdslError(Diagnostic("E804", f"invalid_action must be 'raise' or 'noop', not {invalid_action!r}"))
        if observation not in OBSERVATIONS:
            raise MdpdslError(Diagnostic("E804", f"observation must be one of {', '.join(OBSERVATIONS)}, not {observation!r}"))
        if render_mode not in (None, "ansi"):
            raise MdpdslError(Diagnostic("E804", f"render_mode must be None or 'ansi', not {render_mode!r}"))
        if max_episode_steps is not None and int(max_episode_steps) < 1:
            raise MdpdslError(Diagnostic("E804", "max_episode_steps must be at least 1"))
        if model.n_states == 0 or model.init_index.size == 0:
            raise MdpdslError(Diagnostic("E408", "the model has no initial state to reset to"))
        self.model = model
        self.discount = float(model.discount)
        self.max_episode_steps = None if max_episode_steps is None else int(max_episode_steps)
        self.invalid_action = invalid_action
        self.invalid_reward = float(invalid_reward)
        self.render_mode = render_mode
        self.observation = observation
        self.observation_space = _observation_space(model, observation)
        self.action_space = spaces.Discrete(model.n_actions)
        P = model.P.tocsr()
        self._indptr = P.indptr
        self._indices = P.indices
        self._cum = _row_cumsums(P)
        self._R = np.asarray(model.R, dtype=np.float64)
        self._mask = np.asarray(model.mask, dtype=bool)
        self._terminal = np.asarray(model.terminal, dtype=bool)
        self._init_index = np.asarray(model.init_index, dtype=np.int64)
        p = np.asarray(model.init_prob, dtype=np.float64)
        self._init_cum = np.cumsum(p / p.sum())
        self._starts = np.array([c.lo if c.kind == "range" else 0 for c in model.codec.components], dtype=np.int64)
        self._state: Optional[int] = None
        self._steps = 0
        self._done = False

    # ---------------------------------------------------------------- helpers
    def action_mask(self, state: Optional[int] = None) -> np.ndarray:
        """The ``int8`` mask of available actions in ``state`` (default: the current state)."""
        s = self._current() if state is None else int(state)
        return self._mask[s].astype(np.int8)

    def action_masks(self) -> np.ndarray:
        """The available actions of the current state as booleans (what sb3-contrib's ``MaskablePPO`` calls)."""
        return self._mask[self._current()].copy()

    def observe(self, state: int):
        """The observation of state index ``state`` in this environment's ``observation`` form."""
        if self.observation == "index":
            return np.int64(state)
        values = self._values(state)
        if self.observation == "components":
            return values
        return {name: np.int64(v) for name, v in zip(self.model.codec.names, values.tolist(), strict=True)}

    def _values(self, state: int) -> np.ndarray:
        codec = self.model.codec
        digits = codec.digits(np.array([state], dtype=np.int64))[0]
        return digits + self._starts

    def _current(self) -> int:
        if self._state is None:
            raise MdpdslError(Diagnostic("E802", "the environment has not been reset", hint="call env.reset() first"))
        return self._state

    def _info(self, s: int) -> dict[str, Any]:
        return {"action_mask": self._mask[s].astype(np.int8), "state": self.model.codec.state(s)}

    # ---------------------------------------------------------------- gymnasium API
    def reset(self, *, seed: Optional[int] = None, options: Optional[dict] = None):
        """Start an episode in a state drawn from the initial distribution.

        Parameters
        ----------
        seed:
            Seeds the environment's generator (``self.np_random``).
        options:
            ``{"state": index, valuation dict or "x=1,y=2" text}`` starts in
            that state instead.

        Returns
        -------
        tuple
            ``(observation, info)``.
        """
        super().reset(seed=seed)
        if options and "state" in options:
            st = options["state"]
            s = int(st) if isinstance(st, (int, np.integer)) else self.model.state_index(st)
            if not 0 <= s < self.model.n_states:
                raise MdpdslError(Diagnostic("E802", f"state {s} is out of range 0..{self.model.n_states - 1}"))
        else:
            k = int(np.searchsorted(self._init_cum, self.np_random.random(), side="right"))
            s = int(self._init_index[min(k, self._init_index.size - 1)])
        self._state = s
        self._steps = 0
        self._done = bool(self._terminal[s])
        return self.observe(s), self._info(s)

    def step(self, action):
        """Take ``action`` in the current state.

        Returns
        -------
        tuple
            ``(observation, reward, terminated, truncated, info)``.

        Raises
        ------
        MdpdslError
            ``E802`` for an action outside ``0..A-1``, an unavailable action
            (with ``invalid_action="raise"``), a step before :meth:`reset` or
            after the episode ended.
        """
        s = self._current()
        if self._done:
            raise MdpdslError(Diagnostic("E802", "the episode has ended (terminal state or time limit)",
                                         hint="call env.reset() to start a new episode"))
        try:
            a = int(action)
        except (TypeError, ValueError):
            raise MdpdslError(Diagnostic("E802", f"action {action!r} is not an action index")) from None
        if not 0 <= a < self.model.n_actions:
            raise MdpdslError(Diagnostic("E802", f"action {a} is out of range 0..{self.model.n_actions - 1}"))
        self._steps += 1
        if not self._mask[s, a]:
            if self.invalid_action == "raise":
                raise MdpdslError(Diagnostic(
                    "E802", f"action '{self.model.action_names[a]}' is not available in state {self.model.codec.format(s)}",
                    hint="pick an action with info['action_mask'] == 1, or create the env with invalid_action='noop'"))
            nxt, reward = s, self.invalid_reward
        else:
            row = s * self.model.n_actions + a
            lo, hi = self._indptr[row], self._indptr[row + 1]
            k = int(np.searchsorted(self._cum[lo:hi], self.np_random.random(), side="right"))
            nxt = int(self._indices[lo + min(k, hi - lo - 1)])
            reward = float(self._R[s, a])
        self._state = nxt
        terminated = bool(self._terminal[nxt])
        truncated = (not terminated and self.max_episode_steps is not None and self._steps >= self.max_episode_steps)
        self._done = terminated or truncated
        return self.observe(nxt), reward, terminated, bool(truncated), self._info(nxt)

    def render(self):
        """With ``render_mode="ansi"``: the current state as ``x=1,y=2,...`` text."""
        if self.render_mode != "ansi":
            return None
        return self.model.codec.format(self._current()) + "\n"


def _observation_space(model, observation: str):
    """``Discrete(S)``, or the components' values as ``MultiDiscrete`` / ``Dict`` (ranges start at their ``lo``)."""
    if observation == "index":
        return spaces.Discrete(model.n_states)
    comps = model.codec.components
    sizes = np.array([c.size for c in comps], dtype=np.int64)
    starts = np.array([c.lo if c.kind == "range" else 0 for c in comps], dtype=np.int64)
    if observation == "components":
        return spaces.MultiDiscrete(sizes, start=starts, dtype=np.int64)
    return spaces.Dict({c.name: spaces.Discrete(int(n), start=int(lo)) for c, n, lo in zip(comps, sizes, starts, strict=True)})


def _row_cumsums(P) -> np.ndarray:
    """Per CSR row, the cumulative sums of its entries, normalised to end at exactly 1."""
    data = np.asarray(P.data, dtype=np.float64)
    cum = np.cumsum(data)
    starts = P.indptr[:-1]
    ends = P.indptr[1:]
    nonempty = ends > starts
    base = np.zeros(P.shape[0])
    base[nonempty] = np.where(starts[nonempty] > 0, cum[np.maximum(starts[nonempty] - 1, 0)], 0.0)
    out = cum - np.repeat(base, ends - starts)
    total = np.repeat(np.where(nonempty, out[np.maximum(ends - 1, 0)] if out.size else 0.0, 1.0), ends - starts)
    return out / total if out.size else out


def make_env(model=None, *, path=None, params=None, reachable: bool = False, **options) -> MdpEnv:
    """An :class:`MdpEnv` from a compiled model or from a model file (the ``mdpdsl/Mdp-v0`` entry point).

    Parameters
    ----------
    model:
        A :class:`~mdpdsl.model.CompiledModel`; or leave it out and give ``path``.
    path:
        A ``.mdp`` file to compile.
    params:
        Parameter overrides for ``path`` (``{"N": 20}``).
    reachable:
        Compile only the states reachable from the initial distribution.
    options:
        Passed to :class:`MdpEnv`.
    """
    if (model is None) == (path is None):
        raise MdpdslError(Diagnostic("E804", "give either a compiled model or a model path, not both or neither"))
    if model is None:
        from ..compiler import compile_file

        model = compile_file(path, params=params, reachable=reachable)
    return MdpEnv(model, **options)


register(gym)  # for "mdpdsl.gym_env:mdpdsl/Mdp-v0" (importing mdpdsl registers it too)
