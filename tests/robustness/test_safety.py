"""Issue 9.5: no pickle/eval of user files; strict JSON and TOML readers; result-folder paths never escape."""

from __future__ import annotations

import ast
import json
from pathlib import Path

import pytest

SRC = Path(__file__).resolve().parents[2] / "src" / "handdyn"

_FORBIDDEN_MODULES = {"pickle", "cPickle", "dill", "cloudpickle", "marshal", "shelve", "joblib"}
_FORBIDDEN_CALLS = {"eval", "exec", "compile", "__import__", "input"}
_FORBIDDEN_ATTRS = {("yaml", "load"), ("yaml", "unsafe_load"), ("pd", "read_pickle"), ("pandas", "read_pickle"),
                    ("os", "system"), ("os", "popen"), ("np", "fromfile")}


def _violations(path: Path) -> list[str]:
    tree = ast.parse(path.read_text(encoding="utf-8"), filename=str(path))
    out = []
    for node in ast.walk(tree):
        where = f"{path.name}:{getattr(node, 'lineno', '?')}"
        if isinstance(node, ast.Import):
            out += [f"{where} import {a.name}" for a in node.names if a.name.split(".")[0] in _FORBIDDEN_MODULES]
        elif isinstance(node, ast.ImportFrom) and (node.module or "").split(".")[0] in _FORBIDDEN_MODULES:
            out.append(f"{where} from {node.module} import")
        elif isinstance(node, ast.Call):
            f = node.func
            if isinstance(f, ast.Name) and f.id in _FORBIDDEN_CALLS:
                out.append(f"{where} {f.id}()")
            if isinstance(f, ast.Attribute) and isinstance(f.value, ast.Name) and (f.value.id, f.attr) in _FORBIDDEN_ATTRS:
                out.append(f"{where} {f.value.id}.{f.attr}()")
            for kw in node.keywords:  # np.load(..., allow_pickle=True), subprocess(..., shell=True)
                if kw.arg in ("allow_pickle", "shell") and not (isinstance(kw.value, ast.Constant)
                                                                and kw.value.value is False):
                    out.append(f"{where} {kw.arg}=...")
            if isinstance(f, ast.Attribute) and f.attr == "load" and isinstance(f.value, ast.Name) \
                    and f.value.id in ("np", "numpy"):
                out.append(f"{where} np.load() (pickled object arrays)")
    return out


# The one exception, and exactly what it may do: handdyn.figure_process pickles figure jobs to the drawing
# processes it forked itself, over anonymous pipes only they and the command hold.  Nothing it unpickles
# comes from a file or from outside the process (the data are the command's own arrays).
_ALLOWED = {"figure_process.py": {"import pickle"}}


def _unexcused(path: Path) -> list[str]:
    allowed = _ALLOWED.get(path.name, set())
    return [v for v in _violations(path) if v.split(" ", 1)[1] not in allowed]


def test_no_unsafe_deserialisation_or_code_execution_in_the_package():
    files = sorted(SRC.rglob("*.py"))
    assert len(files) > 30
    bad = [v for p in files for v in _unexcused(p)]
    assert not bad, bad


def test_the_pickle_exception_is_the_drawing_processes_pipes_only():
    """figure_process reads pickles only from its pipes (``os.read`` on a file descriptor), never opens a
    file, and is the only module allowed pickle."""
    src = (SRC / "figure_process.py").read_text(encoding="utf-8")
    tree = ast.parse(src)
    calls = {(n.func.value.id, n.func.attr) for n in ast.walk(tree) if isinstance(n, ast.Call)
             and isinstance(n.func, ast.Attribute) and isinstance(n.func.value, ast.Name)}
    assert ("pickle", "loads") in calls and ("pickle", "load") not in calls
    assert not any(isinstance(n, ast.Call) and isinstance(n.func, ast.Name) and n.func.id == "open"
                   for n in ast.walk(tree))
    assert set(_ALLOWED) == {"figure_process.py"}


def test_the_scanner_finds_what_it_looks_for(tmp_path):
    """The scan itself can fail: each forbidden form in a sample file is reported."""
    sample = tmp_path / "probe.py"
    code = ("import pickle\nfrom dill import loads\nimport numpy as np\nimport yaml\nimport subprocess\n"
            "eval('1')\nexec('x=1')\nyaml.load(s)\nnp.load('f.npy', allow_pickle=True)\n"
            "subprocess.run('ls', shell=True)\n")
    sample.write_text(code)
    found = _violations(sample)
    assert len(found) >= 8, found


def test_strict_json_helper():
    from handdyn.core.io import loads_strict_json
    from handdyn.errors import InputError

    assert loads_strict_json('{"a": 1.5, "b": [null, true]}', "x.json") == {"a": 1.5, "b": [None, True]}
    for bad, frag in [('{"a": NaN}', "NaN"), ('{"a": -Infinity}', "Infinity"), ('{"a": 1, "a": 2}', "duplicated"),
                      ('{"a": {"b": 1, "b": 1}}', "duplicated"), ("[" * 100000, "JSON"), ('{"a": 1', "invalid")]:
        with pytest.raises(InputError, match=frag) as e:
            loads_strict_json(bad, "x.json")
        assert "x.json" in str(e.value) and "\n" not in str(e.value)


def test_every_summary_we_write_is_strict_json(tmp_path):
    from handdyn.core.results import OutputDir

    with OutputDir(tmp_path / "o") as od:
        od.write_json("summary.json", {"a": float("nan"), "b": [float("inf"), 1.0]})
    text = (tmp_path / "o" / "summary.json").read_text()
    assert json.loads(text, parse_constant=lambda c: pytest.fail(c)) == {"a": None, "b": [None, 1.0]}


def test_toml_is_strict(tmp_path):
    from handdyn.core.parameters import load_model
    from handdyn.errors import InputError

    for text in ("[preprocessing]\nlowpass_hz = 5.0\nlowpass_hz = 5.0\n", "[preprocessing]\n[preprocessing]\n",
                 "x = 1\nx.y = 2\n", "[a]\nb = 1 # ok\nc = \n"):
        m = tmp_path / "m.toml"
        m.write_text(text)
        with pytest.raises(InputError, match="m.toml"):
            load_model(m)


@pytest.mark.parametrize("name", ["../escape.csv", "../../etc/passwd", "/tmp/abs.csv", "a/../../x.json"])
def test_output_folder_paths_never_escape(tmp_path, name):
    from handdyn.core.results import OutputDir
    from handdyn.errors import OutputError

    with pytest.raises(OutputError, match="outside the results folder"):
        with OutputDir(tmp_path / "o") as od:
            od.write_text(name, "x")
    assert not (tmp_path / "o").exists() and not (tmp_path / "escape.csv").exists()


def test_output_folder_refuses_a_symlink_inside_pointing_out(tmp_path):
    from handdyn.core.results import OutputDir
    from handdyn.errors import OutputError

    outside = tmp_path / "outside"
    outside.mkdir()
    with pytest.raises(OutputError, match="outside"):
        with OutputDir(tmp_path / "o") as od:
            (od.tmp / "sub").symlink_to(outside, target_is_directory=True)
            od.write_text("sub/x.txt", "x")
    assert list(outside.iterdir()) == []


@pytest.mark.parametrize("name", ["../../evil", "/etc/passwd", "..", "a/b\\c", "name with spaces"])
def test_study_record_names_stay_in_the_store(tmp_path, name):
    from handdyn.analysis.study import TrialStore
    from handdyn.errors import OutputError

    store = TrialStore(tmp_path / "out")
    if name == "..":
        with pytest.raises(OutputError, match="empty file name"):
            store.path(name)
        return
    p = store.path(name)
    assert p.parent == store.folder and p.name.endswith(".json") and "/" not in p.name[:-5]


def test_study_store_reads_records_strictly(tmp_path):
    """A tampered record (NaN token, duplicated key) is not trusted: the trial counts as not done and reruns."""
    from handdyn.analysis.study import TrialStore

    store = TrialStore(tmp_path / "out", config_hash="h")
    store.save({"name": "t1", "status": "ok"})
    store.save({"name": "t2", "status": "ok"})
    assert store.pending(["t1", "t2"]) == []
    p = store.path("t1")
    p.write_text(p.read_text().replace('"status": "ok"', '"status": "ok", "rmse": NaN'))
    q = store.path("t2")
    q.write_text(q.read_text().replace('"status": "ok"', '"status": "failed", "status": "ok"'))
    assert store.pending(["t1", "t2"]) == ["t1", "t2"]
