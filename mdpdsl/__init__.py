"""mdpdsl: a declarative language and compiler for Markov decision processes.

The public API is small:

- :func:`compile_file`, :func:`compile` — ``.mdp`` text to a :class:`CompiledModel`;
- :func:`check`, :func:`check_file` — parse and check only;
- :func:`load` — read a model saved with :meth:`CompiledModel.save`;
- :class:`MdpdslError` — raised for every bad model, file or option.

Importing mdpdsl also makes the Gymnasium id ``mdpdsl/Mdp-v0`` available to
``gymnasium.make`` (see :mod:`mdpdsl.interop.gym_registration`).
"""

from .compiler import check, check_file, compile, compile_file
from .errors import Diagnostic, MdpdslError
from .interop.gym_registration import install as _install_gym_registration
from .model import CompiledModel, StateCodec, load

# gymnasium.make("mdpdsl/Mdp-v0", ...) works after `import mdpdsl`; Gymnasium itself is not imported here.
_install_gym_registration()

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
