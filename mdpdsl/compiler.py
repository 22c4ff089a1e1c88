"""The compiler pipeline: source text -> AST -> IR -> CompiledModel.

These are the functions re-exported as :func:`mdpdsl.compile`,
:func:`mdpdsl.compile_file` and :func:`mdpdsl.check`.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Callable, Mapping, Optional, Sequence, Union

from .errors import Diagnostic, MdpdslError
from .files import note_input
from .ir import ModelIR
from .lower import DEFAULT_MAX_STATES, compile_ir
from .model import CompiledModel
from .parse import parse
from .resolve import resolve

__all__ = ["check", "check_file", "compile", "compile_file", "read_source"]


#: ``data_root=``: a directory, or several, that every data file must resolve inside (``None``: no restriction).
DataRoot = Optional[Union[str, os.PathLike, Sequence[Union[str, os.PathLike]]]]


def read_source(path: str | os.PathLike) -> str:
    """Read a model file, turning OS errors into :class:`MdpdslError` (``E803``); the file is noted as an input."""
    p = Path(path)
    try:
        text = p.read_text(encoding="utf-8")
        note_input(p)
        return text
    except FileNotFoundError:
        raise MdpdslError(Diagnostic("E803", f"no such file: {p}")) from None
    except IsADirectoryError:
        raise MdpdslError(Diagnostic("E803", f"{p} is a directory, not a .mdp file")) from None
    except (OSError, UnicodeDecodeError) as exc:
        raise MdpdslError(Diagnostic("E803", f"cannot read {p}: {exc}")) from None


def checked_params(params) -> Mapping[str, object]:
    """``params`` as given to :func:`check`, :func:`compile` and friends: a mapping of names to values.

    Raises
    ------
    MdpdslError
        ``E804`` for anything else (e.g. a list of ``"N=5"`` strings) or a name that is not a string.
    """
    if params is None:
        return {}
    if not isinstance(params, Mapping):
        raise MdpdslError(Diagnostic("E804", f"params must be a mapping of parameter names to values, "
                                             f"not a {type(params).__name__}",
                                     hint="for example params={'N': 50, 'T': 8}"))
    bad = [k for k in params if not isinstance(k, str)]
    if bad:
        raise MdpdslError(Diagnostic("E804", f"parameter names must be strings, not {bad[0]!r}",
                                     hint="for example params={'N': 50}"))
    return params


def check(text: str, *, path: str = "<string>", params: Optional[Mapping[str, object]] = None,
          base_dir: Optional[str | os.PathLike] = None, data_root: DataRoot = None) -> ModelIR:
    """Parse and check model text; return its IR.

    Parameters
    ----------
    text:
        ``.mdp`` source.
    path:
        Name used in diagnostics.
    params:
        Parameter overrides (``{"N": 50}`` or ``{"N": "50"}``).
    base_dir:
        Directory that relative data-file paths are resolved against.
    data_root:
        For models you do not trust: a directory (or a list of them) that
        every data file must resolve inside, after ``..`` and symbolic links
        (``E806`` otherwise).  ``None``: data files may be anywhere.

    Raises
    ------
    MdpdslError
        With every syntax or semantic error found; ``E804`` when ``params`` is not a mapping.
    """
    params = checked_params(params)
    model = parse(text, path)
    return resolve(model, params, Path(base_dir) if base_dir is not None else None, data_root=data_root)


def check_file(path: str | os.PathLike, params: Optional[Mapping[str, object]] = None, *,
               data_root: DataRoot = None) -> ModelIR:
    """:func:`check` a file (data files resolve relative to it)."""
    params = checked_params(params)
    text = read_source(path)
    return check(text, path=str(path), params=params, base_dir=Path(path).resolve().parent, data_root=data_root)


def compile(text: str, *, path: str = "<string>", params: Optional[Mapping[str, object]] = None,
            reachable: bool = False, max_states: Optional[int] = DEFAULT_MAX_STATES,
            base_dir: Optional[str | os.PathLike] = None, data_root: DataRoot = None,
            progress: Optional[Callable[[int, int], None]] = None) -> CompiledModel:
    """Compile model text to a :class:`~mdpdsl.model.CompiledModel`.

    Parameters
    ----------
    text:
        ``.mdp`` source.
    path:
        Name used in diagnostics.
    params:
        Parameter overrides.
    reachable:
        Keep only states reachable from the initial distribution (default:
        the full product, so that a policy exists for *every* state).
    max_states:
        Refuse full builds above this many states; ``None`` disables the guard.
    base_dir:
        Directory for relative data-file paths (default: current directory).
    data_root:
        Directory (or directories) every data file must resolve inside (see :func:`check`).
    progress:
        ``progress(done, total)`` callback, called per block.

    Examples
    --------
    >>> import mdpdsl
    >>> m = mdpdsl.compile('''
    ... mdp coin
    ... discount 0.9
    ... state heads : bool init false
    ... action flip : 0.5 : heads' = true | 0.5 : heads' = false
    ... reward win : 1 when heads
    ... ''')
    >>> m.n_states, m.n_actions, m.n_transitions
    (2, 1, 4)
    """
    mir = check(text, path=path, params=params, base_dir=base_dir, data_root=data_root)
    return compile_ir(mir, reachable=reachable, max_states=max_states, progress=progress)


def compile_file(path: str | os.PathLike, params: Optional[Mapping[str, object]] = None, *,
                 reachable: bool = False, max_states: Optional[int] = DEFAULT_MAX_STATES,
                 data_root: DataRoot = None, progress: Optional[Callable[[int, int], None]] = None) -> CompiledModel:
    """Compile a ``.mdp`` file (see :func:`compile`)."""
    mir = check_file(path, params, data_root=data_root)
    return compile_ir(mir, reachable=reachable, max_states=max_states, progress=progress)
