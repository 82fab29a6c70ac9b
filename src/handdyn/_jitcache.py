"""A cross-process cache of traced and lowered jitted functions (``jax.export``).

A fresh handdyn process spends most of a short run tracing and lowering its JAX kernels: the persistent
compilation cache (``_jaxconfig``) serves the XLA compiles, but JAX keeps no cache of traces.
:func:`cached_jit` is a drop-in for ``partial(jax.jit, static_argnames=...)`` that, per call signature,
exports the traced and lowered function once (StableHLO, ``jax.export``), keeps it on disk under the
compilation cache folder (``handdyn-export/``) and, in later processes, calls the stored module instead of
tracing the Python function again: what is left is a trivial trace of the call and a compile, which the
compilation cache serves.

A stale kernel giving wrong numbers would be the worst failure, so the key is conservative: the function's
module and qualified name, the static arguments (type and repr), the pytree structure and abstract values
(shape, dtype, weak type) of the dynamic arguments, the JAX and jaxlib versions, the backend, the devices,
JAX's configuration flags (x64 among them), and a hash of every file of the installed handdyn package
(any code change invalidates every entry).  Anything unexpected - no cache folder, a read-only disk, an
argument that is not an array, a static argument without a meaningful repr, an export JAX refuses, a
corrupt or foreign file - falls back to plain ``jax.jit`` and never raises because of the cache.  Called
while tracing (inside another jit, vmap, grad), it is plain ``jax.jit``.

``HANDDYN_TRACE_CACHE=off`` (or ``HANDDYN_JAX_CACHE=off``, which disables the compilation cache) turns it
off.

The stored file is this module's own format: a checksummed JSON header with the
:class:`jax.export.Exported` fields and the output structure, then the StableHLO bytes (no pickle:
reading a file never runs code).  Not ``Exported.serialize``: that needs the ``flatbuffers`` package,
which is no dependency of handdyn, and it drops the weak types of the outputs, which plain ``jax.jit``
keeps (they steer later dtype promotion, so dropping them could change results).
"""

from __future__ import annotations

import functools
import hashlib
import inspect
import os
import json
import shutil
import sys
import threading
import time
import weakref
from pathlib import Path

import jax
import numpy as np
from jax import export as jax_export

from .core.atomic import atomic_write

FORMAT = 2                      # bump on any change of the key or of the file layout
SUBDIR = "handdyn-export"
_MAGIC = b"handdyn-export\x00"
_OFF = ("", "0", "off", "none", "false", "no")

# Configuration flags that cannot change a trace (caches, logging, debugging output); every other flag of
# jax.config is part of the key.
_IGNORED_FLAG_PREFIXES = ("jax_compilation_cache", "jax_persistent_cache", "jax_log", "jax_explain_cache",
                          "jax_raise_persistent_cache", "jax_logging_level", "jax_debug_log_modules",
                          "jax_pprint", "jax_traceback", "jax_tracer_error", "jax_dump_ir",
                          "jax_include_debug_info_in_dumps", "jax_include_full_tracebacks",
                          "jax_hlo_source_file", "jax_source_url")

_state_lock = threading.Lock()
_process_key: str | None = None     # the per-process part of every key (versions, flags, source hash)
_MISSING = object()

# Counters of this process (tests and diagnostics): entries exported, loaded from disk, plain-jit fallbacks.
stats = {"exported": 0, "loaded": 0, "fallback": 0, "written": 0}

# Static argument values that stand for code defined outside the package (a time family registered by a
# user, passed by name): the source hash of the key does not cover that code, so a stored trace could be
# stale.  {argument name: predicate(value) -> True when the call must not use stored traces}.
_uncached_statics: dict = {}
_instances: "weakref.WeakSet" = weakref.WeakSet()


def exclude_static(argname: str, predicate) -> None:
    """Calls whose static argument ``argname`` (by name or position) has a value for which
    ``predicate(value)`` is true never use stored traces: plain ``jax.jit`` traces them in every process."""
    _uncached_statics[str(argname)] = predicate


def forget_traces() -> None:
    """Drop every trace this process holds (the in-memory entries of every cached function and JAX's own
    jit caches), e.g. after the code a static argument names was replaced.  Stored files are kept."""
    for inst in list(_instances):
        inst._entries.clear()
    jax.clear_caches()


# Compiled kernels stay in memory while JAX's caches hold them, and each one's machine code occupies dozens of
# memory mappings (XLA's CPU code is many small modules).  A process that compiles or loads kernels for ever
# new shapes (a folder fit of 140 recordings: about 2,000 mappings per recording) reaches the kernel's limit
# on mappings per process (vm.max_map_count, 65,530 by default) after some 30 recordings, and XLA then fails
# with "LLVM compilation error: Cannot allocate memory".  Dropping the caches unmaps them (measured: 11,621
# -> 660 mappings); kernels still needed are loaded again from the persistent cache (0.1-0.2 s each).
_MAPS_FRACTION = 0.5
_MAPS_EVERY_S = 2.0
_maps_checked = [0.0]


def _map_counts() -> tuple[int, int] | None:
    """(memory mappings of this process, the system's limit), or None where /proc does not tell (not Linux)."""
    try:
        with open("/proc/sys/vm/max_map_count", "rb") as f:
            limit = int(f.read().strip())
        with open("/proc/self/maps", "rb") as f:
            return f.read().count(b"\n"), limit
    except (OSError, ValueError):
        return None


def release_kernels_if_crowded(fraction: float = _MAPS_FRACTION, every_s: float = _MAPS_EVERY_S) -> bool:
    """Drop JAX's in-memory compiled kernels (``jax.clear_caches``; traces and stored files are kept) when
    this process's memory mappings exceed ``fraction`` of the system's limit, checked at most every
    ``every_s`` seconds (counting costs ~40 ms at 30,000 mappings).  Called at the entry of Stage I's and
    Stage II's batch solves, the places long runs pass through between kernels.  Returns whether it
    dropped them."""
    now = time.monotonic()
    with _state_lock:
        if now - _maps_checked[0] < every_s:
            return False
        _maps_checked[0] = now
    counts = _map_counts()
    if counts is None or counts[0] <= fraction * counts[1]:
        return False
    jax.clear_caches()
    return True


def cache_dir() -> Path | None:
    """The folder of the stored exports, or None when the cache is off."""
    if os.environ.get("HANDDYN_TRACE_CACHE", "on").strip().lower() in _OFF:
        return None
    if os.environ.get("HANDDYN_JAX_CACHE", "on").strip().lower() in _OFF:
        return None
    base = jax.config.jax_compilation_cache_dir
    if not base:
        return None
    return Path(base) / SUBDIR


def source_hash() -> str:
    """SHA-256 over the relative path and bytes of every file of the handdyn package (not __pycache__)."""
    root = Path(__file__).resolve().parent
    h = hashlib.sha256()
    for p in sorted(root.rglob("*")):
        if not p.is_file() or "__pycache__" in p.parts or p.suffix in (".pyc", ".pyo"):
            continue
        h.update(p.relative_to(root).as_posix().encode())
        h.update(b"\x00")
        h.update(p.read_bytes())
        h.update(b"\x00")
    return h.hexdigest()


def _flags() -> str:
    vals = jax.config.values
    return ";".join(f"{k}={vals[k]!r}" for k in sorted(vals)
                    if not k.startswith(_IGNORED_FLAG_PREFIXES))


def process_key() -> str:
    """Versions, backend, devices, flags and source hash: computed once per process."""
    global _process_key
    with _state_lock:
        if _process_key is None:
            import jaxlib
            devs = jax.devices()
            _process_key = "\n".join([
                f"format={FORMAT}", f"jax={jax.__version__}", f"jaxlib={jaxlib.__version__}",
                f"numpy={np.__version__}", f"python={sys.version_info[:3]}",
                f"backend={jax.default_backend()}",
                f"devices={[(d.platform, d.device_kind) for d in devs]}",
                f"x64={jax.config.jax_enable_x64}", f"flags={_flags()}", f"source={source_hash()}"])
        return _process_key


def _static_repr(v) -> str | None:
    r = repr(v)
    if " at 0x" in r:      # default object repr: says nothing about the value
        return None
    return f"{type(v).__module__}.{type(v).__qualname__}:{r}"


def _aval(leaf):
    a = jax.typeof(leaf)
    if not isinstance(a, jax.core.ShapedArray) or jax.dtypes.issubdtype(a.dtype, jax.dtypes.extended):
        raise TypeError("not a plain array")
    return a


def _tracing(leaves) -> bool:
    if any(isinstance(x, jax.core.Tracer) for x in leaves):
        return True
    try:
        from jax._src import core as _core
        return not _core.trace_state_clean()
    except Exception:   # private API gone: the tracer check above still holds
        return False


def _trace_context() -> tuple:
    """The thread-local configuration jax.jit keys its own caches on (context managers such as
    ``jax.numpy_rank_promotion`` included), less the axis environment (empty outside transformations)."""
    try:
        from jax._src import config as _config
        from jax._src import core as _core
        return tuple(v for v in _config.trace_context() if not isinstance(v, _core.AxisEnv))
    except Exception:   # private API gone: the global flags in process_key() still hold
        return ()


# Calling a stored module makes JAX register its CPU LAPACK handlers first, which imports all of
# scipy.linalg for the BLAS/LAPACK function pointers: 0.15-0.2 s of a short command (``forces``, ``fit``),
# although no handdyn kernel calls LAPACK (Stage I's and Stage II's solves are written out in XLA
# operations).  A module without any custom call needs no handler, so for such a module the registration
# is skipped while it is lowered (a thread-local flag: other threads' lowerings are untouched).
_no_custom_calls = threading.local()


def _uses_custom_calls(mlir_bytes: bytes) -> bool:
    """Whether a serialized StableHLO module has a custom call (the op's name is in the bytecode's strings;
    a false positive only costs the registration)."""
    return b"custom_call" in bytes(mlir_bytes)


def _install_lapack_guard() -> None:
    try:
        from jax._src.export import _export as _ex
        orig = _ex._ensure_backends_initialized
    except Exception:   # private API gone: JAX registers the handlers as before
        return
    if getattr(orig, "handdyn_guard", False):
        return

    def ensure_backends_initialized(platforms):
        if getattr(_no_custom_calls, "on", False):
            return None
        return orig(platforms)
    ensure_backends_initialized.handdyn_guard = True
    _ex._ensure_backends_initialized = ensure_backends_initialized


_install_lapack_guard()


class _Entry:
    """A callable over the flat dynamic leaves built from an :class:`~jax.export.Exported`."""

    def __init__(self, exp: jax_export.Exported, out_tree, name: str):
        def call(*flat):
            return exp.call(*flat)
        call.__name__ = call.__qualname__ = name
        self.jitted = jax.jit(call)
        self.out_tree = out_tree
        self.lapack_free = not _uses_custom_calls(exp.mlir_module_serialized)

    def _guarded(self, fn):
        if not self.lapack_free:
            return fn()
        _no_custom_calls.on = True
        try:
            return fn()
        finally:
            _no_custom_calls.on = False

    def compile(self, leaves) -> None:
        """Compile the kernel (in practice: load it from the persistent cache) without running it.  The
        executable lands in JAX's own caches, which the later call uses; a call made while another thread
        still compiles the same kernel waits for it instead of compiling it again (JAX's own rule, relied on
        by :meth:`CachedJit.preload` and tested)."""
        self._guarded(lambda: self.jitted.lower(*leaves).compile())

    def __call__(self, leaves):
        return self.out_tree.unflatten(self._guarded(lambda: self.jitted(*leaves)))


def _encode_tree(td) -> dict:
    """A pytree structure as plain JSON data: tuples, lists, dicts, None, leaves and NamedTuple classes (by
    module and name).  Anything else raises (that entry is then not stored)."""
    tu = jax.tree_util
    if tu.treedef_is_leaf(td):
        return {"t": "none"} if td.num_leaves == 0 else {"t": "leaf"}
    kind, aux = td.node_data()
    kids = [_encode_tree(c) for c in td.children()]
    if kind is tuple:
        return {"t": "tuple", "c": kids}
    if kind is list:
        return {"t": "list", "c": kids}
    if kind is dict:
        return {"t": "dict", "k": [str(k) for k in aux], "c": kids}
    if isinstance(kind, type) and issubclass(kind, tuple) and hasattr(kind, "_fields") and aux is None:
        return {"t": "namedtuple", "m": kind.__module__, "n": kind.__qualname__, "c": kids}
    raise TypeError(f"pytree node {kind!r} is not stored")


def _decode_tree(d: dict):
    """Inverse of :func:`_encode_tree`.  A NamedTuple class is looked up among the modules already imported
    (nothing is imported or executed because of a file's content)."""
    def skeleton(e):
        t = e["t"]
        if t == "leaf":
            return 0
        if t == "none":
            return None
        kids = [skeleton(c) for c in e["c"]]
        if t == "tuple":
            return tuple(kids)
        if t == "list":
            return kids
        if t == "dict":
            return dict(zip(e["k"], kids))
        if t == "namedtuple":
            obj = sys.modules[e["m"]]
            for part in e["n"].split("."):
                obj = getattr(obj, part)
            if not (isinstance(obj, type) and issubclass(obj, tuple) and hasattr(obj, "_fields")):
                raise TypeError("not a NamedTuple")
            return obj(*kids)
        raise ValueError(f"unknown node {t!r}")
    return jax.tree_util.tree_structure(skeleton(d))


def _serialize(key: str, exp: jax_export.Exported, out_tree) -> bytes:
    """MAGIC, SHA-256 of the rest, 8-byte length of a JSON header, the header, the StableHLO bytes."""
    def avals(av):
        return [[[int(d) for d in a.shape], np.dtype(a.dtype).str, bool(a.weak_type)] for a in av]
    head = json.dumps({
        "key": key, "fun_name": exp.fun_name, "in_avals": avals(exp.in_avals), "out_avals": avals(exp.out_avals),
        "platforms": list(exp.platforms), "nr_devices": int(exp.nr_devices),
        "ccv": int(exp.calling_convention_version), "kept": [int(i) for i in exp.module_kept_var_idx],
        "has_named": bool(exp._has_named_shardings), "out_tree": _encode_tree(out_tree)}).encode()
    payload = len(head).to_bytes(8, "little") + head + bytes(exp.mlir_module_serialized)
    return _MAGIC + hashlib.sha256(payload).digest() + payload


def _read(blob: bytes) -> tuple[dict, bytes]:
    """The JSON header and the StableHLO bytes of a stored file (:func:`_serialize`), checksum verified."""
    if not blob.startswith(_MAGIC):
        raise ValueError("not a handdyn export")
    digest, payload = blob[len(_MAGIC):len(_MAGIC) + 32], blob[len(_MAGIC) + 32:]
    if hashlib.sha256(payload).digest() != digest:
        raise ValueError("checksum mismatch")
    n = int.from_bytes(payload[:8], "little")
    return json.loads(payload[8:8 + n].decode()), payload[8 + n:]


def _deserialize(blob: bytes, key: str):
    d, mlir = _read(blob)
    d["mlir"] = mlir
    d["platforms"], d["kept"] = tuple(d["platforms"]), tuple(d["kept"])
    d["out_tree"] = _decode_tree(d["out_tree"])
    if d["key"] != key:
        raise ValueError("key mismatch")

    def avals(av):
        return tuple(jax.core.ShapedArray(tuple(s), np.dtype(t), weak_type=w) for s, t, w in av)
    ins, outs = avals(d["in_avals"]), avals(d["out_avals"])
    tu = jax.tree_util
    exp = jax_export.Exported(
        fun_name=d["fun_name"], in_tree=tu.tree_structure((tuple(range(len(ins))), {})), in_avals=ins,
        out_tree=tu.tree_structure(list(range(len(outs)))), out_avals=outs, _has_named_shardings=d["has_named"],
        _in_named_shardings=(None,) * len(ins), _out_named_shardings=(None,) * len(outs),
        in_shardings_hlo=(None,) * len(ins), out_shardings_hlo=(None,) * len(outs), nr_devices=d["nr_devices"],
        platforms=d["platforms"], ordered_effects=(), unordered_effects=(), disabled_safety_checks=(),
        mlir_module_serialized=d["mlir"], calling_convention_version=d["ccv"], module_kept_var_idx=d["kept"],
        uses_global_constants=False, _get_vjp=None)
    return exp, d["out_tree"]


def _storable(exp: jax_export.Exported) -> bool:
    # only what _serialize writes: one device, no shardings, no effects, no shape polymorphism
    return (exp.nr_devices == 1 and not exp.ordered_effects and not exp.unordered_effects
            and not exp.disabled_safety_checks and not exp.uses_global_constants
            and all(s is None for s in exp.in_shardings_hlo + exp.out_shardings_hlo)
            and all(s is None for s in exp._in_named_shardings + exp._out_named_shardings))


def _write_atomic(path: Path, blob: bytes) -> None:
    # concurrent writers of the same key each write a whole file; a cache entry needs no fsync (a torn or
    # missing file after a crash is rejected by its checksum and rebuilt)
    atomic_write(path, blob, fsync=False)


_generation_dir: Path | None = None
KEEP_DAYS = 14     # folders of other code versions unused this long are removed


def _generation(folder: Path) -> Path:
    """The subfolder of this process's code version (``process_key``); on first use it is marked as used
    (mtime) and folders of other versions unused for KEEP_DAYS are removed: every code change makes a new
    generation, and without pruning the folder would only grow."""
    global _generation_dir
    gen = folder / hashlib.sha256(process_key().encode()).hexdigest()[:16]
    with _state_lock:
        if _generation_dir == gen:
            return gen
    try:
        gen.mkdir(parents=True, exist_ok=True)
        os.utime(gen)
        cutoff = time.time() - KEEP_DAYS * 86400
        for old in folder.iterdir():
            if old == gen or old.stat().st_mtime >= cutoff:
                continue
            if old.is_dir():
                shutil.rmtree(old, ignore_errors=True)  # another process may still read it: it re-exports
            else:
                old.unlink()
    except OSError:
        pass
    with _state_lock:
        _generation_dir = gen
    return gen


class CachedJit:
    """``jax.jit(fun, static_argnames=..., static_argnums=...)`` with the cross-process trace cache.

    Attributes other than the call (``lower``, ``trace``, ``eval_shape``, ...) are those of the plain
    jitted function.
    """

    def __init__(self, fun, *, static_argnames=(), static_argnums=()):
        if isinstance(static_argnames, str):
            static_argnames = (static_argnames,)
        if isinstance(static_argnums, int):
            static_argnums = (static_argnums,)
        self._fun = fun
        # static_argnums only when given: an explicit () stops jax.jit from finding the positions of the
        # static_argnames, and a positional static argument on the plain-jit path would then be traced
        self._jit = jax.jit(fun, static_argnames=static_argnames,
                            **({"static_argnums": static_argnums} if static_argnums else {}))
        functools.update_wrapper(self, fun)
        # names <-> positions as jax.jit resolves them, so f(x, 3) and f(x, kappa=3) are both static
        params = list(inspect.signature(fun).parameters.values())
        positional = [p.name for p in params if p.kind in (p.POSITIONAL_ONLY, p.POSITIONAL_OR_KEYWORD)]
        nums = {i % len(positional) if positional else i for i in static_argnums}
        self._static_nums = frozenset(nums | {i for i, n in enumerate(positional) if n in static_argnames})
        self._static_names = frozenset(set(static_argnames) | {positional[i] for i in nums if i < len(positional)})
        self._has_varargs = any(p.kind == p.VAR_POSITIONAL for p in params)
        self._name = f"{fun.__module__}.{fun.__qualname__}"
        self._positional = positional
        self._entries: dict = {}
        self._modhash: str | None = None
        self._lock = threading.Lock()
        _instances.add(self)

    def __getattr__(self, name):
        return getattr(self._jit, name)

    def __call__(self, *args, **kwargs):
        entry, leaves, mem_key = self._resolve(args, kwargs)
        if entry is None:
            return self._jit(*args, **kwargs)
        try:
            return entry(leaves)
        except Exception:
            # a stored module the runtime does not accept: forget it for this process, use plain jit
            self._entries[mem_key] = None
            stats["fallback"] += 1
            return self._jit(*args, **kwargs)

    def preload(self, *args, **kwargs) -> None:
        """Compile the call signature of ``args`` / ``kwargs`` (values ignored; shapes, dtypes and static
        arguments as the later call's) without running it, e.g. on a host thread while the caller does other
        work: a fresh process then loads several kernels from the persistent cache at once.  Never raises
        because of the cache; a signature that is not stored is compiled by plain ``jax.jit``."""
        entry, leaves, _ = self._resolve(args, kwargs)
        try:
            if entry is None:
                self._jit.lower(*args, **kwargs).compile()
            else:
                entry.compile(leaves)
        except Exception:   # the call itself will say what is wrong
            pass

    def _resolve(self, args, kwargs):
        """(entry, dynamic leaves, memory key) of a call; entry None: the call goes to plain ``jax.jit``."""
        folder = cache_dir()
        if folder is None or self._has_varargs or jax.config.jax_disable_jit:
            return None, None, None
        try:
            statics, dyn_args, dyn_kwargs = [], [], {}
            for i, a in enumerate(args):
                if i in self._static_nums:
                    statics.append((i, a))
                else:
                    dyn_args.append(a)
            for k, v in kwargs.items():
                if k in self._static_names:
                    statics.append((k, v))
                else:
                    dyn_kwargs[k] = v
            leaves, tree = jax.tree_util.tree_flatten((tuple(dyn_args), dyn_kwargs))
            if _tracing(leaves):
                return None, None, None
            avals = tuple(_aval(x) for x in leaves)
            mem_key = (tuple(statics), tree, tuple((a.shape, a.dtype, a.weak_type) for a in avals),
                       _trace_context())
            hash(mem_key)
        except Exception:
            stats["fallback"] += 1
            return None, None, None
        entry = self._entries.get(mem_key, _MISSING)
        if entry is _MISSING:
            with self._lock:
                entry = self._entries.get(mem_key, _MISSING)
                if entry is _MISSING:
                    entry = self._make(folder, args, kwargs, statics, tree, avals, mem_key[-1])
                    self._entries[mem_key] = entry
        if entry is None:
            stats["fallback"] += 1
        return entry, leaves, mem_key

    def _key(self, statics, tree, avals, context=()) -> str | None:
        reprs = []
        for k, v in sorted(statics, key=lambda kv: str(kv[0])):
            name = self._positional[k] if isinstance(k, int) and k < len(self._positional) else k
            excluded = _uncached_statics.get(str(name))
            if excluded is not None and excluded(v):
                return None
            r = _static_repr(v)
            if r is None:
                return None
            reprs.append(f"{k}={r}")
        ctx = repr(context)
        if " at 0x" in ctx:
            return None
        return "\n".join([process_key(), f"context={ctx}", f"fun={self._name}", f"module={self._module_hash()}",
                          f"static={reprs}", f"tree={tree}",
                          f"avals={[(a.shape, str(a.dtype), a.weak_type) for a in avals]}"])

    def _module_hash(self) -> str:
        # the defining file too: the package hash does not cover a function defined outside handdyn
        if self._modhash is None:
            f = getattr(sys.modules.get(self._fun.__module__), "__file__", None)
            if not f:
                raise ValueError("no source file")
            self._modhash = hashlib.sha256(Path(f).read_bytes()).hexdigest()
        return self._modhash

    def _make(self, folder: Path, args, kwargs, statics, tree, avals, context) -> _Entry | None:
        """The entry of one call signature: loaded from disk, else exported (and written); None: plain jit."""
        try:
            key = self._key(statics, tree, avals, context)
            if key is None:
                return None
            digest = hashlib.sha256(key.encode()).hexdigest()[:40]
            path = _generation(folder) / f"{self._fun.__qualname__}-{digest}.hdx"
            name = f"{self._fun.__name__}_exported"
        except Exception:
            return None
        try:
            exp, out_tree = _deserialize(path.read_bytes(), key)
            entry = _Entry(exp, out_tree, name)
            stats["loaded"] += 1
            return entry
        except Exception:   # absent, unreadable, corrupt, foreign: export again
            pass
        try:
            exp, out_tree = self._export(args, kwargs, statics, tree, avals)
        except Exception:
            return None
        stats["exported"] += 1
        entry = _Entry(exp, out_tree, name)
        if _storable(exp):
            try:
                _write_atomic(path, _serialize(key, exp, out_tree))
                stats["written"] += 1
            except Exception:  # read-only or full disk, an output structure that is not stored: this process only
                pass
        return entry

    def _export(self, args, kwargs, statics, tree, avals):
        static_pos = {k: v for k, v in statics if isinstance(k, int)}
        static_kw = {k: v for k, v in statics if isinstance(k, str)}
        n_pos = len(args)
        fun = self._fun
        out_box = []

        def flat(*leaves):
            dyn_args, dyn_kwargs = jax.tree_util.tree_unflatten(tree, leaves)
            it = iter(dyn_args)
            full = [static_pos[i] if i in static_pos else next(it) for i in range(n_pos)]
            out = fun(*full, **dyn_kwargs, **static_kw)
            out_leaves, out_tree = jax.tree_util.tree_flatten(out)
            out_box.append(out_tree)
            return out_leaves

        flat.__name__ = flat.__qualname__ = fun.__name__
        specs = [jax.ShapeDtypeStruct(a.shape, a.dtype, weak_type=a.weak_type) for a in avals]
        exp = jax_export.export(jax.jit(flat))(*specs)
        return exp, out_box[-1]


def cached_jit(fun=None, *, static_argnames=(), static_argnums=()):
    """``jax.jit`` with the cross-process trace cache; usable as ``cached_jit(f, static_argnames=...)``,
    ``@cached_jit`` or ``@cached_jit(static_argnames=...)``."""
    if fun is None:
        return functools.partial(cached_jit, static_argnames=static_argnames, static_argnums=static_argnums)
    return CachedJit(fun, static_argnames=static_argnames, static_argnums=static_argnums)
