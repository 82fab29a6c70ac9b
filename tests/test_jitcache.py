"""The cross-process trace cache (handdyn._jitcache): same results as plain jit, loads instead of tracing
in a fresh process, conservative keys, safe fall-backs."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import textwrap
from pathlib import Path
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from handdyn import _jitcache as jc

REPO = Path(__file__).resolve().parents[1]


class Inp(NamedTuple):
    a: object
    b: object


class Out(NamedTuple):
    s: object
    loop: object
    n: object


TRACES = []


def kernel(inp: Inp, scale, max_iter, *, mode: str, cell: bool):
    """A NamedTuple in, a NamedTuple out, a while_loop with a traced bound, float64 and a weak scalar."""
    TRACES.append(mode)     # Python side effect: runs only when the function is traced
    x = jnp.sin(inp.a) @ inp.b * scale
    if cell:
        x = x + 1.0

    def body(c):
        i, v = c
        return i + 1, v * 1.000001 + jnp.cos(v) * 1e-3
    n, v = jax.lax.while_loop(lambda c: c[0] < max_iter, body, (jnp.int32(0), x))
    return Out(v if mode == "a" else -v, v.sum(), n)


def _args(seed=0):
    rng = np.random.default_rng(seed)
    return Inp(rng.normal(size=(5, 4)), rng.normal(size=(4, 3))), 0.7, np.int32(9)


@pytest.fixture
def cache(tmp_path, monkeypatch):
    """Stored exports go to a fresh temporary folder."""
    folder = tmp_path / "export"
    monkeypatch.delenv("HANDDYN_TRACE_CACHE", raising=False)
    monkeypatch.setattr(jc, "cache_dir", lambda: folder)
    return folder


def _same(x, y):
    lx, tx = jax.tree_util.tree_flatten(x)
    ly, ty = jax.tree_util.tree_flatten(y)
    assert tx == ty
    for u, v in zip(lx, ly):
        assert u.dtype == v.dtype and u.shape == v.shape and u.weak_type == v.weak_type
        np.testing.assert_array_equal(np.asarray(u), np.asarray(v))   # bit for bit (NaN-free values)


def test_identical_to_plain_jit_and_loaded_from_disk(cache):
    plain = jax.jit(kernel, static_argnames=("mode", "cell"))(*_args(), mode="a", cell=True)
    n0 = len(TRACES)
    first = jc.cached_jit(kernel, static_argnames=("mode", "cell"))
    r1 = first(*_args(), mode="a", cell=True)
    assert isinstance(r1, Out) and len(TRACES) == n0 + 1
    _same(r1, plain)
    assert len(list(cache.rglob("*.hdx"))) == 1
    first(*_args(1), mode="a", cell=True)        # same signature: no new trace, no new file
    assert len(TRACES) == n0 + 1 and len(list(cache.rglob("*.hdx"))) == 1
    # a new wrapper (empty memory) reads the stored export: no trace of the Python function
    loaded = jc.stats["loaded"]
    r2 = jc.cached_jit(kernel, static_argnames=("mode", "cell"))(*_args(), mode="a", cell=True)
    assert len(TRACES) == n0 + 1 and jc.stats["loaded"] == loaded + 1
    _same(r2, plain)


def test_positional_static_and_decorator_form(cache):
    @jc.cached_jit(static_argnames=("k",))
    def f(x, k):
        return x * k
    x = np.arange(4.0)
    np.testing.assert_array_equal(f(x, 3), x * 3)            # k static although passed positionally
    np.testing.assert_array_equal(f(x, k=4), x * 4)
    assert len(list(cache.rglob("*.hdx"))) == 2


def test_weak_types_survive_the_disk(cache):
    def g(s, x):
        return s * 2.0, x + s      # weak scalar out, strong array out
    plain = jax.jit(g)(1.5, np.ones(3, np.float32))
    jc.cached_jit(g)(1.5, np.ones(3, np.float32))
    loaded = jc.cached_jit(g)(1.5, np.ones(3, np.float32))
    assert plain[0].weak_type and loaded[0].weak_type
    assert loaded[1].dtype == np.float32
    _same(loaded, plain)


def test_keys_change_with_static_args_and_source(cache, monkeypatch):
    f = jc.cached_jit(kernel, static_argnames=("mode", "cell"))
    leaves, tree = jax.tree_util.tree_flatten((_args(), {}))
    avals = tuple(jax.typeof(x) for x in leaves)
    k_a = f._key([("mode", "a"), ("cell", True)], tree, avals)
    assert k_a == f._key([("cell", True), ("mode", "a")], tree, avals)       # order of keywords is no part
    assert k_a != f._key([("mode", "b"), ("cell", True)], tree, avals)
    assert k_a != f._key([("mode", "a"), ("cell", 1)], tree, avals)          # True and 1: other types
    other = tuple(jax.typeof(x) for x in jax.tree_util.tree_leaves(_args()[0]._replace(a=np.ones((6, 4)))))
    assert k_a != f._key([("mode", "a"), ("cell", True)], tree, other + avals[2:])
    assert f._key([("mode", object()), ("cell", True)], tree, avals) is None  # no meaningful repr: no cache
    # any change of a handdyn file changes every key
    monkeypatch.setattr(jc, "_process_key", None)
    monkeypatch.setattr(jc, "source_hash", lambda: "0" * 64)
    assert k_a != f._key([("mode", "a"), ("cell", True)], tree, avals)
    n0 = len(TRACES)
    f(*_args(), mode="a", cell=True)
    monkeypatch.setattr(jc, "_process_key", None)
    monkeypatch.setattr(jc, "source_hash", lambda: "1" * 64)
    jc.cached_jit(kernel, static_argnames=("mode", "cell"))(*_args(), mode="a", cell=True)
    assert len(TRACES) == n0 + 2 and len(list(cache.rglob("*.hdx"))) == 2   # traced again, a second entry


def test_source_hash_covers_the_package():
    assert jc.source_hash() == jc.source_hash() and len(jc.source_hash()) == 64


@pytest.mark.parametrize("damage", ["flip", "truncate", "garbage"])
def test_corrupt_file_falls_back(cache, damage):
    plain = jax.jit(kernel, static_argnames=("mode", "cell"))(*_args(), mode="b", cell=False)
    jc.cached_jit(kernel, static_argnames=("mode", "cell"))(*_args(), mode="b", cell=False)
    (path,) = cache.rglob("*.hdx")
    blob = bytearray(path.read_bytes())
    if damage == "flip":
        blob[len(blob) // 2] ^= 0xFF
    elif damage == "truncate":
        blob = blob[: len(blob) // 3]
    else:
        blob = bytearray(b"not an export at all")
    path.write_bytes(bytes(blob))
    n0, loaded = len(TRACES), jc.stats["loaded"]
    r = jc.cached_jit(kernel, static_argnames=("mode", "cell"))(*_args(), mode="b", cell=False)
    _same(r, plain)
    assert jc.stats["loaded"] == loaded and len(TRACES) == n0 + 1      # traced again, not loaded
    jc._deserialize(path.read_bytes(), _stored_key(path))      # and rewritten whole


def _stored_key(path):
    return jc._read(path.read_bytes())[0]["key"]


@pytest.mark.parametrize("var", ["HANDDYN_TRACE_CACHE", "HANDDYN_JAX_CACHE"])
def test_disabled_by_env(tmp_path, monkeypatch, var):
    monkeypatch.setenv(var, "off")
    assert jc.cache_dir() is None
    x = _args()
    plain = jax.jit(kernel, static_argnames=("mode", "cell"))(*x, mode="a", cell=False)
    _same(jc.cached_jit(kernel, static_argnames=("mode", "cell"))(*x, mode="a", cell=False), plain)


def test_read_only_folder_falls_back(tmp_path, monkeypatch):
    blocker = tmp_path / "file"
    blocker.write_text("a file where the cache folder should be")
    monkeypatch.setattr(jc, "cache_dir", lambda: blocker / "export")
    plain = jax.jit(kernel, static_argnames=("mode", "cell"))(*_args(), mode="a", cell=False)
    _same(jc.cached_jit(kernel, static_argnames=("mode", "cell"))(*_args(), mode="a", cell=False), plain)


def test_non_array_argument_falls_back(cache):
    f = jc.cached_jit(lambda x, n: x * len(n), static_argnames=())
    with pytest.raises(TypeError):      # the error plain jit gives for a string argument
        f(np.ones(2), "abc")
    assert not list(cache.rglob("*.hdx"))


def test_inside_outer_transformations(cache):
    f = jc.cached_jit(kernel, static_argnames=("mode", "cell"))
    inp, scale, it = _args()
    outer = jax.jit(lambda i: f(i, scale, it, mode="a", cell=True).loop)(inp)
    np.testing.assert_array_equal(outer, jax.jit(kernel, static_argnames=("mode", "cell"))(
        inp, scale, it, mode="a", cell=True).loop)
    batched = jax.vmap(lambda a: f(Inp(a, inp.b), scale, it, mode="a", cell=True).loop)(np.stack([inp.a] * 2))
    assert batched.shape == (2,)
    plain = jax.jit(kernel, static_argnames=("mode", "cell"))
    _, t = jax.jvp(lambda s: f(inp, s, it, mode="a", cell=False).loop, (scale,), (1.0,))
    _, t_plain = jax.jvp(lambda s: plain(inp, s, it, mode="a", cell=False).loop, (scale,), (1.0,))
    np.testing.assert_array_equal(t, t_plain)
    lin = jc.cached_jit(lambda x, s: jnp.sum(jnp.sin(x) * s))
    np.testing.assert_allclose(jax.grad(lambda s: lin(inp.a, s))(scale), np.sum(np.sin(inp.a)))  # reverse mode
    assert not list(cache.rglob("*.hdx"))       # every call was under a trace: nothing exported


_CHILD = textwrap.dedent("""
    import json, sys
    import jax, jax.numpy as jnp, numpy as np
    from handdyn import _jitcache as jc
    traces = []
    def f(x, n, *, k):
        traces.append(1)
        return {"y": jax.lax.fori_loop(0, n, lambda i, c: c * 1.5 + jnp.sin(c), x) * k}
    g = jc.cached_jit(f, static_argnames=("k",))
    y = g(np.linspace(0.0, 1.0, 7), np.int32(5), k=2)["y"]
    print(json.dumps({"traces": len(traces), "stats": jc.stats, "y": [float(v).hex() for v in np.asarray(y)]}))
""")


def _child_runner(tmp_path, source: str):
    """A function that runs ``source`` in a fresh Python process with the trace cache on and its caches
    under ``tmp_path``, and returns the JSON of its last output line."""
    script = tmp_path / "child.py"
    script.write_text(source)
    env = dict(os.environ, HANDDYN_JAX_CACHE=str(tmp_path / "jax"),
               PYTHONPATH=os.pathsep.join([str(REPO / "src"), os.environ.get("PYTHONPATH", "")]))
    env.pop("HANDDYN_TRACE_CACHE", None)

    def child():
        r = subprocess.run([sys.executable, str(script)], env=env, capture_output=True, text=True, timeout=120)
        assert r.returncode == 0, r.stderr
        return json.loads(r.stdout.strip().splitlines()[-1])
    return child


def test_fresh_process_loads_instead_of_tracing(tmp_path):
    child = _child_runner(tmp_path, _CHILD)
    one, two = child(), child()
    assert one["traces"] == 1 and one["stats"]["written"] == 1
    assert two["traces"] == 0 and two["stats"]["loaded"] == 1 and two["stats"]["exported"] == 0
    assert one["y"] == two["y"]
    assert len(list((tmp_path / "jax" / jc.SUBDIR).rglob("*.hdx"))) == 1


def test_old_generations_are_pruned(cache):
    old, recent = cache / ("0" * 16), cache / ("1" * 16)
    for d in (old, recent):
        d.mkdir(parents=True)
        (d / "x.hdx").write_bytes(b"stale")
    stale = cache / "kernel-0.hdx"        # a file of an older layout
    stale.write_bytes(b"stale")
    month = 30 * 86400
    for p in (old, stale):
        os.utime(p, (p.stat().st_atime - month, p.stat().st_mtime - month))
    jc.cached_jit(kernel, static_argnames=("mode", "cell"))(*_args(), mode="a", cell=False)
    assert not old.exists() and not stale.exists() and recent.exists()
    assert len(list(cache.rglob("*.hdx"))) == 2


def test_output_structure_round_trips_without_pickle():
    """The stored output structure: tuples, lists, dicts, None and NamedTuples come back equal; a NamedTuple
    whose module is not imported, or an unknown node, is refused (nothing is imported because of a file)."""
    from handdyn.stage2.backends import Eval
    tree = jax.tree_util.tree_structure(((1, [2, None]), {"x": 3, "a": 4}, Eval(*range(10)), None))
    enc = jc._encode_tree(tree)
    assert json.loads(json.dumps(enc)) == enc
    assert jc._decode_tree(enc) == tree
    bad = {"t": "namedtuple", "m": "no_such_module_xyz", "n": "C", "c": []}
    with pytest.raises(KeyError):
        jc._decode_tree(bad)
    with pytest.raises(ValueError):
        jc._decode_tree({"t": "function", "c": []})


# ------------------------------------------------------------------ library manners (issue 19, item 5)
def test_import_keeps_the_platform_and_sets_float64(tmp_path):
    """Importing handdyn must not force JAX onto the CPU (a GPU user keeps the GPU); float64 is required."""
    code = textwrap.dedent("""
        import jax
        before = jax.config.jax_platforms
        import handdyn
        import jax.numpy as jnp
        print(repr(before), repr(jax.config.jax_platforms), jax.config.jax_enable_x64, jnp.ones(1).dtype)
    """)
    env = {k: v for k, v in os.environ.items() if k != "JAX_PLATFORMS"}
    env["HANDDYN_JAX_CACHE"] = str(tmp_path / "jax")
    r = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    before, after, x64, dtype = r.stdout.split()
    assert after == before, f"import handdyn changed jax_platforms from {before} to {after}"
    assert x64 == "True" and dtype == "float64"


def test_a_family_from_outside_is_never_served_a_stored_trace(cache):
    """A time family registered from outside the package is not covered by the source hash: calls naming it
    bypass the stored traces, and replacing it in the process drops the traces made with the old one."""
    from handdyn.core.dynamics import ChainParams
    from handdyn.stage1 import actuator
    from handdyn.stage1.simulate import Boundary, simulate

    p = np.tile(np.array([1e-3, 1e-4, 1e-3, 1e-4, 8.0, 3.0])[:, None], (1, 3))
    chain = ChainParams(np.array([0.045, 0.026, 0.018]), np.array([0.02, 0.01, 0.005]),
                        np.array([0.02, 0.012, 0.008]), np.array([4e-6, 8e-7, 2e-7]))
    bd = Boundary(np.full(3, 0.2), np.zeros(3), np.full(3, 0.9), np.zeros(3), 0.6)

    def run(family):
        return np.asarray(simulate(p, chain, bd, 1 / 120, 24, family=family).theta)

    run("gamma")                                    # a built-in family: exported (or loaded) as usual
    n0, files0 = dict(jc.stats), sorted(cache.rglob("*.hdx"))
    assert files0
    slow = actuator.TimeFamily("test-outside", lambda t, T, a: actuator.q_gamma(t, T, 0.5 * a),
                               actuator.s_beta, "gamma with half the rate")
    try:
        actuator.register_family(slow)
        a = run("test-outside")
        assert jc.stats["exported"] == n0["exported"] and jc.stats["loaded"] == n0["loaded"]
        assert jc.stats["fallback"] > n0["fallback"]
        assert sorted(cache.rglob("*.hdx")) == files0                  # nothing stored for it
        # the same name with other functions: the result follows the new functions, not an old trace
        actuator.register_family(actuator.TimeFamily("test-outside", actuator.q_gamma, actuator.s_beta, "gamma"))
        b = run("test-outside")
        np.testing.assert_array_equal(b, run("gamma"))
        assert np.max(np.abs(a - b)) > 1e-3
        with pytest.raises(ValueError):
            actuator.register_family(actuator.TimeFamily("gamma", actuator.q_gamma, actuator.s_beta, "no"))
    finally:
        actuator.FAMILIES.pop("test-outside", None)


@pytest.mark.parametrize("var", ["HANDDYN_TRACE_CACHE", "HANDDYN_JAX_CACHE"])
def test_plain_jit_path_keeps_positional_static_arguments(tmp_path, monkeypatch, var):
    """With the trace cache off (or on any fall-back to plain jit) a static argument named in
    ``static_argnames`` but passed by position must stay static (it sizes a loop here)."""
    monkeypatch.setenv(var, "off")

    def f(x, n):
        return jnp.sum(jnp.stack([x * k for k in range(n)]))

    g = jc.cached_jit(f, static_argnames=("n",))
    assert float(g(jnp.float64(2.0), 3)) == 6.0
    assert float(g(jnp.float64(2.0), n=4)) == 12.0


def test_import_handdyn_leaves_jax_unloaded_and_configures_it_on_import(tmp_path):
    """``import handdyn`` does not import JAX (start-up latency, issue 22); the first import of JAX, after
    it, gets float64 and handdyn's compilation cache all the same."""
    import subprocess
    import sys

    code = ("import sys, handdyn; assert 'jax' not in sys.modules, 'jax imported by import handdyn'\n"
            "import jax.numpy as jnp, jax\n"
            "assert jnp.ones(1).dtype == jnp.float64\n"
            f"assert jax.config.jax_compilation_cache_dir == {str(tmp_path / 'cache')!r}, jax.config.jax_compilation_cache_dir\n"
            "print('ok')")
    env = dict(__import__("os").environ, HANDDYN_JAX_CACHE=str(tmp_path / "cache"))
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env, timeout=120)
    assert r.returncode == 0 and r.stdout.strip() == "ok", r.stderr[-2000:]


def test_kernels_are_released_when_the_process_nears_the_mapping_limit(monkeypatch):
    """A long run drops JAX's in-memory kernels before the process exhausts vm.max_map_count (XLA then fails
    with 'Cannot allocate memory'); below the threshold, and within the throttle interval, nothing happens."""
    import jax
    import jax.numpy as jnp

    from handdyn import _jitcache as jc

    cleared = []
    monkeypatch.setattr(jax, "clear_caches", lambda: cleared.append(1))
    monkeypatch.setattr(jc, "_maps_checked", [0.0])
    monkeypatch.setattr(jc, "_map_counts", lambda: (1000, 65530))
    assert jc.release_kernels_if_crowded(every_s=0.0) is False and not cleared
    monkeypatch.setattr(jc, "_map_counts", lambda: (40000, 65530))
    assert jc.release_kernels_if_crowded(every_s=0.0) is True and cleared == [1]
    assert jc.release_kernels_if_crowded(every_s=3600.0) is False and cleared == [1]     # throttled
    monkeypatch.setattr(jc, "_map_counts", lambda: None)                                 # no /proc: never
    assert jc.release_kernels_if_crowded(every_s=0.0) is False
    monkeypatch.undo()
    real = jc._map_counts()
    if real is not None:                                   # Linux: the real count is a positive number
        assert real[0] > 0 and real[1] > 0
    # after a real release the kernels still compute (they are compiled or loaded again)
    f = jax.jit(lambda x: x * 2.0)
    assert float(f(jnp.float64(1.5))) == 3.0
    jax.clear_caches()
    assert float(f(jnp.float64(2.5))) == 5.0


_LAPACK_CHILD = textwrap.dedent("""
    import json, sys
    import jax, jax.numpy as jnp, numpy as np
    from handdyn import _jitcache as jc
    plain = jc.cached_jit(lambda x: jnp.sin(x) @ x)
    solve = jc.cached_jit(lambda a, b: jnp.linalg.solve(a, b))
    a = np.eye(3) * 2.0 + 0.1
    y = plain(a)
    before = "scipy.linalg" in sys.modules
    x = solve(a, np.ones(3))
    print(json.dumps({"stats": jc.stats, "scipy_linalg_before_solve": before,
                      "y": [float(v).hex() for v in np.asarray(y).ravel()],
                      "x": [float(v).hex() for v in np.asarray(x)]}))
""")


def test_a_stored_module_without_custom_calls_skips_the_lapack_registration(tmp_path):
    """Loading a stored kernel that has no custom call does not register JAX's LAPACK handlers (which
    imports all of scipy.linalg, 0.15-0.2 s of a short command); one with a LAPACK call still does, and both
    give plain jax.jit's numbers."""
    child = _child_runner(tmp_path, _LAPACK_CHILD)
    child()
    two = child()
    assert two["stats"]["loaded"] == 2
    assert two["scipy_linalg_before_solve"] is False
    a = np.eye(3) * 2.0 + 0.1
    np.testing.assert_array_equal([float.fromhex(v) for v in two["x"]], np.asarray(jax.jit(
        lambda a, b: jnp.linalg.solve(a, b))(a, np.ones(3))))
    np.testing.assert_array_equal([float.fromhex(v) for v in two["y"]],
                                  np.asarray(jax.jit(lambda x: jnp.sin(x) @ x)(a)).ravel())
    assert jc._uses_custom_calls(b"..stablehlo.custom_call..") and not jc._uses_custom_calls(b"stablehlo.add")


def _count_compiles(monkeypatch):
    """Counter of XLA compilations (each a compile or a persistent-cache read) in this process, by module."""
    from jax._src import compiler
    seen: list[str] = []
    orig = compiler.compile_or_get_cached

    def counting(backend, computation, *a, **k):
        seen.append(str(computation.operation.attributes["sym_name"]))
        return orig(backend, computation, *a, **k)
    monkeypatch.setattr(compiler, "compile_or_get_cached", counting)
    return seen


def test_preload_compiles_without_running_and_the_call_uses_it(cache, monkeypatch):
    seen = _count_compiles(monkeypatch)
    plain = jax.jit(kernel, static_argnames=("mode", "cell"))(*_args(2), mode="b", cell=False)
    f = jc.cached_jit(kernel, static_argnames=("mode", "cell"))
    n0 = len(TRACES)
    before = len(seen)
    f.preload(*_args(), mode="b", cell=False)            # values unused: only the signature counts
    assert len(TRACES) == n0 + 1 and len(seen) == before + 1
    _same(f(*_args(2), mode="b", cell=False), plain)     # the preloaded kernel, no second compile
    assert len(seen) == before + 1 and len(TRACES) == n0 + 1
    f.preload("not an array", mode="b", cell=False)      # never raises: the call would say what is wrong


def test_a_preload_and_calls_of_a_new_kernel_at_once_compile_it_once(cache, monkeypatch):
    import threading
    seen = _count_compiles(monkeypatch)
    f = jc.cached_jit(kernel, static_argnames=("mode", "cell"))
    args = (Inp(np.ones((6, 4)), np.ones((4, 2))), 0.5, np.int32(3))
    out: list = []
    start = threading.Barrier(4)

    def call():
        start.wait()
        out.append(f(*args, mode="a", cell=True))

    def preload():
        start.wait()
        f.preload(*args, mode="a", cell=True)
    before = len(seen)
    threads = [threading.Thread(target=preload)] + [threading.Thread(target=call) for _ in range(3)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert len(out) == 3 and len(seen) == before + 1
    for o in out[1:]:
        _same(o, out[0])
