"""Code identity in the cache keys: an edited method is a cache miss without a version bump."""

import json
import os
import shutil
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

from omnibench.fingerprint import closure, fingerprint

from suite_text import suite_toml

ROOT = Path(__file__).resolve().parent.parent
ROOMS = ("methods", "renderers", "reports", "bench", "interop")  # installed as omnibench.<room>

SUITE = suite_toml("fingerprint", seed=3, views=6, heldout_fraction=0.34, methods=["opencv-omnidir-ucm", "ba-ucm"])

# runs the suite with the package found first on PYTHONPATH (the copy) and prints what ran
RUN = textwrap.dedent("""
    import json, sys
    import omnibench.methods.ba as ba
    from omnibench.bench.runner import run_suite
    from omnibench.bench.suite import load_suite
    df = run_suite(load_suite(sys.argv[1]), sys.argv[2], quiet=True, jobs=1, cache_dir=sys.argv[3])
    print(json.dumps({"file": ba.__file__, "calibrations_run": df.attrs["calibrations_run"],
                      "misses": df.attrs["cache_misses"], "f_rel_err": df["f_rel_err"].tolist()}))
""")


@pytest.fixture(scope="module")
def package_copy(tmp_path_factory):
    """The package laid out as installed (omnibench/, omnibench/methods/, ...) in a scratch folder."""
    root = tmp_path_factory.mktemp("pkg")
    ignore = shutil.ignore_patterns("__pycache__")
    shutil.copytree(ROOT / "omnibench", root / "omnibench", ignore=ignore)
    for room in ROOMS:
        shutil.copytree(ROOT / room, root / "omnibench" / room, ignore=ignore)
    (root / "s.toml").write_text(SUITE)
    return root


def _run(root: Path, out: str) -> dict:
    env = {**os.environ, "PYTHONPATH": str(root)}
    proc = subprocess.run([sys.executable, "-c", RUN, str(root / "s.toml"), str(root / out), str(root / "cache")],
                          capture_output=True, text=True, env=env, cwd=root, timeout=600)
    assert proc.returncode == 0, proc.stderr[-3000:]
    return json.loads(proc.stdout.strip().splitlines()[-1])


def _edit(path: Path, old: str, new: str) -> None:
    text = path.read_text()
    assert old in text, old
    path.write_text(text.replace(old, new, 1))


def test_edited_method_source_is_a_cache_miss(package_copy):
    root = package_copy
    ba = root / "omnibench" / "methods" / "ba.py"
    first = _run(root, "o1")
    assert first["file"] == str(ba)  # the copy is what runs
    assert first["calibrations_run"] == 2
    again = _run(root, "o2")
    assert again["calibrations_run"] == 0 and again["misses"]["calibrations"] == 0
    assert again["f_rel_err"] == first["f_rel_err"]

    # comments, blank lines and docstrings are not code: still a hit
    _edit(ba, "def calibrate(self, observations: Observations) -> Calibration:\n",
          "def calibrate(self, observations: Observations) -> Calibration:\n"
          '        """A docstring added."""\n\n        # and a comment\n')
    assert _run(root, "o3")["calibrations_run"] == 0

    # a changed line (a 2 % focal bias after the solve) with no version bump: a miss, and the rows move
    _edit(ba, "        return self.result(observations, params, ",
          "        params = params.copy(); params[:2] *= 1.02\n        return self.result(observations, params, ")
    edited = _run(root, "o4")
    assert edited["calibrations_run"] >= 1 and edited["misses"]["calibrations"] >= 1
    assert edited["misses"]["datasets"] == 0  # the renderer did not change: its entries still hit
    i = 1  # rows in method order: opencv-omnidir-ucm, ba-ucm
    assert edited["f_rel_err"][i] > first["f_rel_err"][i] + 0.01
    assert _run(root, "o5")["calibrations_run"] == 0  # and the new result is cached in turn


def test_closure_follows_lazy_imports_registries_and_worker_scripts():
    names = closure("omnibench.methods.mrcal_peer")
    assert "omnibench.methods.mrcal_worker" in names  # run as a script: named by its file name
    assert "omnibench.methods.models.ucm" in names  # models come by name from the registry
    assert "omnibench.methods.pose" in names  # imported inside Calibration.solve_pose
    assert "omnibench.renderers.scene" not in closure("omnibench.methods.ba")  # methods never see the renderer
    assert fingerprint("omnibench.methods.ba") == fingerprint("omnibench.methods.ba")


def test_external_method_key_covers_the_script_it_runs(tmp_path):
    from omnibench.methods.external import ExternalMethod

    script = tmp_path / "calib.py"
    script.write_text("import sys\nprint('v1')\n")
    m = ExternalMethod(f"{{python}} {script} {{input}} {{output}}")
    before = m.code_identity()
    script.write_text("import sys\n# a comment only\nprint('v1')\n")
    assert m.code_identity() == before
    script.write_text("import sys\nprint('v2')\n")
    assert m.code_identity() != before
    default = ExternalMethod()  # {python} -m omnibench.interop.example_calibrator
    assert "omnibench.interop.example_calibrator" in default.code_identity()
