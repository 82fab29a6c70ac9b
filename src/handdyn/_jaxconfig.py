"""JAX configuration shared by every handdyn module, applied when JAX is first imported.

float64 everywhere (the finger model is stiff and its distal inertia is ~1e-7 kg m^2, float32 loses the
dynamics), and a persistent compilation cache so that the CLI and the test suite do not recompile the
simulation and the solvers on every start.

``import handdyn`` does not import JAX (1-2 s, most of it ``ml_dtypes``): commands that never compute with
it (``--help``, ``report``, reading and checking files) start without it.  Instead :func:`install` puts a
finder on ``sys.meta_path`` that configures JAX right after its module has executed, before any handdyn
code (or anyone's) can create an array; if JAX is already imported, it is configured at once.

handdyn requires float64: importing it sets ``jax_enable_x64`` for the whole process (JAX has one switch),
so other JAX code in the same process computes in float64 too.  It does not choose the platform: JAX's own
default (or ``JAX_PLATFORMS``) decides, so a user with a GPU keeps it.
"""

from __future__ import annotations

import importlib.abc
import importlib.machinery
import os
import sys
from pathlib import Path

_done = False


def configure(jax) -> None:
    """Apply handdyn's settings to the imported ``jax`` module (once)."""
    global _done
    if _done:
        return
    _done = True
    jax.config.update("jax_enable_x64", True)
    cache = os.environ.get("HANDDYN_JAX_CACHE", str(Path.home() / ".cache" / "handdyn" / "jax"))
    if cache.lower() not in ("", "0", "off", "none"):
        try:
            Path(cache).mkdir(parents=True, exist_ok=True)
            jax.config.update("jax_compilation_cache_dir", cache)
            # Cache every compilation, even the quickest: a short command compiles a dozen tiny kernels
            # (eager jnp calls, the jitted helpers' small shapes) at 8-55 ms each, and reads each back
            # from the cache in 1-4 ms (handdyn fit on the bundled example: 0.12 s saved, issue 22).
            jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.0)
            jax.config.update("jax_persistent_cache_min_entry_size_bytes", 0)
        except OSError:  # read-only home: run without the cache rather than fail
            pass


class _Loader(importlib.abc.Loader):
    def __init__(self, inner):
        self._inner = inner

    def create_module(self, spec):
        return self._inner.create_module(spec)

    def exec_module(self, module):
        self._inner.exec_module(module)
        configure(module)


class _Finder(importlib.abc.MetaPathFinder):
    """Finds ``jax`` with the other finders and wraps its loader so that :func:`configure` runs after it."""

    def find_spec(self, fullname, path=None, target=None):
        if fullname != "jax":
            return None
        for finder in sys.meta_path:
            if finder is self or not hasattr(finder, "find_spec"):
                continue
            spec = finder.find_spec(fullname, path, target)
            if spec is not None and spec.loader is not None:
                spec.loader = _Loader(spec.loader)
                return spec
        return None


def install() -> None:
    """Configure JAX now if it is imported, else when it is (see the module docstring)."""
    if "jax" in sys.modules:
        configure(sys.modules["jax"])
    elif not any(isinstance(f, _Finder) for f in sys.meta_path):
        sys.meta_path.insert(0, _Finder())


install()
