"""arjax: Action Robust Reinforcement Learning (Tessler, Efroni, Mannor, ICML 2019) in JAX/Brax.

``import arjax`` gives the Python API (arjax/api.py): ``Config``, ``PRESETS``, ``train``, ``load_run``,
``load_policy``, ``evaluate``. They load lazily, so importing arjax (or a command line that imports
arjax.config) imports no JAX: bad input is refused before JAX starts.
"""

import sys
import types

__version__ = "0.1.0"

_API = {"Config": "arjax.config", "PRESETS": "arjax.config", "ConfigError": "arjax.config",
        "train": "arjax.api", "load_run": "arjax.api", "load_policy": "arjax.api", "evaluate": "arjax.api",
        "Run": "arjax.api", "Policy": "arjax.api"}
__all__ = sorted(_API)


class _Package(types.ModuleType):
    """``arjax.train`` and ``arjax.evaluate`` name both API functions and modules (``python -m arjax.train``).
    Importing a submodule sets it as an attribute of its package; this keeps the API function in that
    attribute instead, while ``import arjax.train`` and ``python -m`` still find the module in sys.modules."""

    def __setattr__(self, name, value):
        if name in _API and isinstance(value, types.ModuleType):
            return
        super().__setattr__(name, value)

    def __getattr__(self, name):
        if name in _API:
            import importlib
            return getattr(importlib.import_module(_API[name]), name)
        raise AttributeError(f"module 'arjax' has no attribute {name!r}")


sys.modules[__name__].__class__ = _Package
