"""A solved policy: values and actions for every state, with how it was obtained.

Saved as ``.npz`` without pickle; exported as CSV of named states.
"""

from __future__ import annotations

import csv
import io
import json
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Mapping, Optional

import numpy as np

from .errors import Diagnostic, MdpdslError
from .files import atomic_write, open_npz
from .model import StateCodec, codec_from_json

__all__ = ["Policy", "LayerValues", "load_policy"]


class LayerValues:
    """State values stored for some clock layers only; indexing another layer is an error."""

    def __init__(self, n_states: int, layer_size: int, layers: dict):
        self.shape = (int(n_states),)
        self.layer_size = int(layer_size)
        self.layers = layers  # layer index -> (layer_size,) array
        self.dtype = np.dtype(np.float64)

    def __len__(self):
        return self.shape[0]

    def __getitem__(self, idx):
        idx = np.asarray(idx, dtype=np.int64)
        lay = idx // self.layer_size
        missing = sorted(set(np.unique(lay).tolist()) - set(self.layers))
        if missing:
            raise MdpdslError(Diagnostic("E802", f"the values of clock layer(s) {missing[:5]} were not kept by the streamed solve",
                                         hint="re-solve with --keep-values all (needs memory for every state's value) "
                                              "or ask for those states with --at"))
        out = np.empty(idx.shape)
        for u in np.unique(lay):
            sel = lay == u
            out[sel] = self.layers[int(u)][idx[sel] - int(u) * self.layer_size]
        return out

    def __array__(self, dtype=None, copy=None):
        full = np.full(self.shape, np.nan)
        for u, v in self.layers.items():
            full[u * self.layer_size:(u + 1) * self.layer_size] = v
        return full if dtype is None else full.astype(dtype)


@dataclass
class Policy:
    """Values and greedy actions of a model's states, plus solver provenance.

    Attributes
    ----------
    values:
        ``(S,)`` value of each state (0 for terminal states).
    actions:
        ``(S,)`` index of the chosen action, ``-1`` where no action is available.
    backend:
        Name of the backend that produced it.
    iterations:
        Sweeps (or episodes, for model-free learners) performed.
    residual:
        Final max-norm change of the values (0 for exact one-pass methods).
    converged:
        Whether the stopping rule was met (``False``: the iteration cap hit first).
    guarantee:
        Human-readable statement of what was reached, e.g. ``"exact"`` or
        ``"|V - V*| <= 1e-08"``.
    error_bound:
        Upper bound on ``max |V - V*|`` when one is known, else ``None``.
    seconds:
        Wall-clock solve time.
    """

    values: np.ndarray
    actions: np.ndarray
    backend: str
    iterations: int
    residual: float
    converged: bool
    guarantee: str
    error_bound: Optional[float]
    seconds: float
    codec: StateCodec
    action_names: list
    discount: float
    model_name: str = ""
    init_index: Optional[np.ndarray] = None
    init_prob: Optional[np.ndarray] = None
    init_defaults: dict = field(default_factory=dict)
    info: dict = field(default_factory=dict)

    # ---------------------------------------------------------------- queries
    @property
    def n_states(self) -> int:
        return int(self.values.shape[0])

    def index(self, state: Mapping[str, object] | str | int) -> int:
        """State index of a named valuation (or an index, checked: ``E802`` unless ``0 <= index < n_states``)."""
        if isinstance(state, (int, np.integer)) and not isinstance(state, (bool, np.bool_)):
            return self.codec.checked_index(state)
        return self.codec.index(state, self.init_defaults)

    def value(self, state: Mapping[str, object] | str | int) -> float:
        """The value of a state given by name -> value (or ``"x=1,y=2"``)."""
        return float(self.values[self.index(state)])

    def action(self, state: Mapping[str, object] | str | int) -> Optional[str]:
        """The name of the action chosen in a state (``None`` where none is available)."""
        a = int(self.actions[self.index(state)])
        return None if a < 0 else self.action_names[a]

    def value_at_init(self) -> float:
        """Expected value under the model's initial distribution."""
        if self.init_index is None:
            raise MdpdslError(Diagnostic("E802", "this policy carries no initial distribution"))
        return float(np.dot(self.init_prob, self.values[self.init_index]))

    def summary(self) -> dict:
        out = {
            "backend": self.backend,
            "iterations": int(self.iterations),
            "residual": float(self.residual),
            "converged": bool(self.converged),
            "guarantee": self.guarantee,
            "error_bound": self.error_bound,
            "solve_seconds": float(self.seconds),
        }
        if self.init_index is not None:
            out["value_at_init"] = self.value_at_init()
        return out

    # ---------------------------------------------------------------- persistence
    def save(self, path: str | os.PathLike) -> Path:
        """Write the policy to ``.npz`` atomically (no pickle)."""
        meta = {
            "kind": "mdpdsl.Policy",
            "format": 1,
            "backend": self.backend,
            "iterations": int(self.iterations),
            "residual": float(self.residual),
            "converged": bool(self.converged),
            "guarantee": self.guarantee,
            "error_bound": self.error_bound,
            "seconds": float(self.seconds),
            "action_names": list(self.action_names),
            "discount": self.discount,
            "model_name": self.model_name,
            "codec": self.codec.to_json(),
            "init_defaults": self.init_defaults,
            "info": _jsonable(self.info),
        }
        arrays = {"meta": None, "actions": self.actions}
        layered = getattr(self.values, "layers", None)
        if layered is not None:  # a streamed solve kept only some layers' values
            meta["layer_size"] = self.values.layer_size
            meta["n_states"] = self.values.shape[0]
            meta["value_layers"] = sorted(int(u) for u in layered)
            for u in meta["value_layers"]:
                arrays[f"values_layer_{u}"] = layered[u]
        else:
            arrays["values"] = np.asarray(self.values)
        arrays["meta"] = np.frombuffer(json.dumps(meta).encode(), dtype=np.uint8)
        if self.codec.codes is not None:
            arrays["codes"] = self.codec.codes
        if self.init_index is not None:
            arrays["init_index"] = self.init_index
            arrays["init_prob"] = self.init_prob
        return atomic_write(path, lambda f: np.savez_compressed(f, **arrays))

    def to_csv(self, path: str | os.PathLike, states: Optional[np.ndarray] = None) -> Path:
        """Export ``state components..., action, value`` rows (all states, or ``states``)."""
        idx = np.arange(self.n_states) if states is None else np.asarray(states)
        names = self.codec.names

        def write(f):
            text = io.StringIO()
            w = csv.writer(text)
            w.writerow(["state"] + names + ["action", "value"])
            chunk = 100_000
            for s in range(0, idx.size, chunk):
                part = idx[s:s + chunk]
                digits = self.codec.digits(part)
                for row, i in zip(digits, part, strict=True):
                    a = int(self.actions[i])
                    vals = [c.format_digit(d) for c, d in zip(self.codec.components, row, strict=True)]
                    w.writerow([int(i)] + vals + ["" if a < 0 else self.action_names[a], repr(float(self.values[i]))])
                f.write(text.getvalue().encode())
                text.seek(0)
                text.truncate()

        return atomic_write(path, write)


def _jsonable(obj):
    if isinstance(obj, dict):
        return {str(k): _jsonable(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_jsonable(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    if isinstance(obj, np.generic):
        return obj.item()
    return obj


def load_policy(path: str | os.PathLike) -> Policy:
    """Read a policy written by :meth:`Policy.save`."""
    with open_npz(path, "mdpdsl.Policy", "an mdpdsl policy",
                  hint="bi-level missions are loaded with 'mdpdsl plan --policy'") as (z, meta):
        codec = codec_from_json(meta["codec"], z["codes"] if "codes" in z else None)
        if "value_layers" in meta:
            values = LayerValues(meta["n_states"], meta["layer_size"],
                                 {u: z[f"values_layer_{u}"] for u in meta["value_layers"]})
        else:
            values = z["values"]
        return Policy(
            values=values, actions=z["actions"], backend=meta["backend"], iterations=meta["iterations"],
            residual=meta["residual"], converged=meta["converged"], guarantee=meta["guarantee"],
            error_bound=meta["error_bound"], seconds=meta["seconds"], codec=codec,
            action_names=meta["action_names"], discount=meta["discount"], model_name=meta.get("model_name", ""),
            init_index=z["init_index"] if "init_index" in z else None,
            init_prob=z["init_prob"] if "init_prob" in z else None,
            init_defaults=meta.get("init_defaults", {}), info=meta.get("info", {}),
        )
