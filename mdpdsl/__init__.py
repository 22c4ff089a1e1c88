"""mdpdsl: a declarative language and compiler for Markov decision processes.

The public API is small:

- :func:`compile_file`, :func:`compile` — ``.mdp`` text to a :class:`CompiledModel`;
- :func:`check`, :func:`check_file` — parse and check only;
- :func:`load` — read a model saved with :meth:`CompiledModel.save`;
- :class:`MdpdslError` — raised for every bad model, file or option.
"""

from .compiler import check, check_file, compile, compile_file
from .errors import Diagnostic, MdpdslError
from .model import CompiledModel, StateCodec, load

__version__ = "0.1.0"

__all__ = [
    "compile",
    "compile_file",
    "check",
    "check_file",
    "load",
    "CompiledModel",
    "StateCodec",
    "MdpdslError",
    "Diagnostic",
    "__version__",
]
