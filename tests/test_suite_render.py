"""Per-rig image realism in suites: ``[rigs.render]`` and the ``render.<name>`` sweep.

A rig's own render table is merged over the suite's ``[suite.render]`` and checked by
``realism_spec``; a ``[[sweeps]]`` entry with ``field = "render.<name>"`` gives one rig per
value. The runner renders and keys a rig's datasets with that merged table, and a rig without
one keys its datasets exactly as before (existing caches and baselines depend on it).
"""

import json
import tomllib
from pathlib import Path
from types import SimpleNamespace

import pytest

from omnibench.bench.suite import line_of, load_suite, parse_suite
from omnibench.errors import ConfigError
from omnibench.renderers.poses import pose_identity
from omnibench.renderers.realism import REALISM_FIELDS, realism_spec
from omnibench.renderers.targets import load_target

from suite_text import suite_toml, write_suite_file

REPO = Path(__file__).resolve().parents[1]
FISH = str(REPO / "bench" / "rigs" / "fisheye-equidistant-180.toml")  # absolute: suites in tmp_path too
FISH_FILE = f'file = "{FISH}"\n'
SUITE_RENDER = {"gamma": 2.2, "read_noise_e": 5.0, "full_well_e": 20000.0}
RIGS = {"hyper": {"rig": {"kind": "hypercatadioptric"}}, "fish": {"file": FISH}}


def _text(rig_render: str = "", sweeps=(), render=SUITE_RENDER) -> str:
    """Two rigs (an inline mirror, the 180-degree fisheye by file); ``rig_render`` follows the fisheye's entry."""
    text = suite_toml("r", seed=1, views=6, methods=["ba-ucm"], rigs=RIGS, sweeps=sweeps, render=render)
    assert FISH_FILE in text
    return text.replace(FISH_FILE, FISH_FILE + rig_render) if rig_render else text


def _suite(rig_render: str = "", sweeps=(), render=SUITE_RENDER):
    text = _text(rig_render, sweeps, render)
    return parse_suite(tomllib.loads(text), text, "bench/suites/r.toml")


def old_dataset_key(entry, target, s, pose, seed, images) -> str:
    """The dataset key as it was before per-rig realism and the pixel sampler: ``s["render"]`` last."""
    import importlib.metadata as md

    from omnibench import __version__
    from omnibench.bench.cache import key
    from omnibench.bench.runner import DATASET_CODE, RENDER_VERSION
    from omnibench.fingerprint import code_fingerprint

    code = code_fingerprint(type(entry.rig), type(target), modules=DATASET_CODE)
    return key("dataset", RENDER_VERSION, code, __version__, md.version("mitsuba"), entry.rig.to_dict(),
               target.spec, pose, s["views"], s["spp"], seed, images, s["render"])


def _key(suite, entry, seed=3, images=True) -> str:
    from omnibench.bench.runner import _dataset_key

    pose = entry.pose if entry.pose is not None else suite.pose
    return _dataset_key(entry, load_target(entry.target or suite.target), suite.spec, pose_identity(pose), seed,
                        images, {})


# -- [rigs.render] -----------------------------------------------------------------------------------
def test_rig_render_table_merges_over_the_suites():
    suite = _suite("[rigs.render]\ndefocus_sigma_px = 1.0\nread_noise_e = 2.0\n")
    hyper, fish = suite.rigs
    assert hyper.render is None
    assert suite.spec["render"] == realism_spec(SUITE_RENDER)
    assert fish.render == realism_spec({**SUITE_RENDER, "defocus_sigma_px": 1.0, "read_noise_e": 2.0})
    assert fish.render["gamma"] == 2.2 and fish.render["read_noise_e"] == 2.0  # the suite's, then the rig's own
    assert fish.render["bit_depth"] == REALISM_FIELDS["bit_depth"].default  # defaults filled


def test_rig_render_table_without_a_suite_render_merges_over_the_defaults():
    fish = _suite("[rigs.render]\nbackground = \"room\"\n", render=None).rigs[1]
    assert fish.render == realism_spec({"background": "room"})


@pytest.mark.parametrize("table,pattern", [
    ("defocus_sigmaa_px = 1.0", r"rig 'fish': unknown field 'render.defocus_sigmaa_px'; valid: background, "
                                r"background_level, bit_depth, defocus_sigma_px, exposure, full_well_e"),
    ("full_well_e = 0.0", r"rig 'fish': render.full_well_e must be positive"),
    ("bit_depth = 12", r"rig 'fish': field 'render.bit_depth' = 12 is not one of: 8, 16"),
    ("shot_noise = 1", r"rig 'fish': field 'render.shot_noise' must be true or false"),
])
def test_rig_render_errors_name_the_rig_the_line_and_the_valid_fields(tmp_path, table, pattern):
    text = _text(f"[rigs.render]\n{table}\n")
    line = line_of(text, '"fish"')
    with pytest.raises(ConfigError, match=rf"s.toml:{line}: {pattern}"):
        load_suite(write_suite_file(tmp_path, text))


def test_a_dataset_rig_refuses_a_render_table(tmp_path):
    folder = REPO / "datasets" / "mei-paracatadioptric"
    rigs = {"real": {"dataset": str(folder)}}
    text = suite_toml("d", seed=1, views=6, methods=["ba-ucm"], rigs=rigs, observations=({"mode": "corners"},))
    assert load_suite(write_suite_file(tmp_path, text)).rigs[0].render is None  # the entry itself is fine
    with pytest.raises(ConfigError, match=r"s.toml:\d+: rigs\[0\] \(real\): a dataset folder brings its own "
                                          r"images; drop \[rigs.render\]"):
        load_suite(write_suite_file(tmp_path, text + "[rigs.render]\ngamma = 2.2\n"))


# -- the render.<name> sweep -------------------------------------------------------------------------
def _noise_sweep(values, field="render.full_well_e"):
    return [{"name": "noise", "field": field, "values": values, "rig": {"kind": "fisheye", "fov_deg": 190.0}}]


def test_render_sweep_gives_one_rig_per_value_over_the_suites_render():
    suite = _suite(sweeps=_noise_sweep([20000.0, 5000.0, 1000]))
    swept = [r for r in suite.rigs if r.sweep]
    assert [r.name for r in swept] == ["noise:full_well_e=20000", "noise:full_well_e=5000", "noise:full_well_e=1000"]
    for r, value in zip(swept, [20000.0, 5000.0, 1000.0]):
        assert r.sweep == {"name": "noise", "field": "render.full_well_e", "value": value}
        assert r.render == realism_spec({**SUITE_RENDER, "full_well_e": value})
        assert r.table == {"kind": "fisheye", "fov_deg": 190.0}  # the base rig, unchanged
        assert r.rig.spec["fov_deg"] == 190.0 and r.observations is None  # the suite's observation modes
    assert [r.render for r in suite.rigs if not r.sweep] == [None, None]


def test_render_sweep_labels_booleans_and_strings():
    names = [r.name for r in _suite(sweeps=_noise_sweep([False, True], "render.shot_noise")).rigs if r.sweep]
    assert names == ["noise:shot_noise=false", "noise:shot_noise=true"]
    names = [r.name for r in _suite(sweeps=_noise_sweep(["black", "room"], "render.background")).rigs if r.sweep]
    assert names == ["noise:background=black", "noise:background=room"]


@pytest.mark.parametrize("field,values,at,pattern", [
    ("render.full_well", [1000.0], "field", r"unknown render field 'render.full_well'; valid: render.background, "
                                            r".*render.full_well_e, render.gamma"),
    ("render", [1000.0], "field", r"unknown render field 'render'; valid: render.background"),
    ("render.full_well_e", [1000.0, 0.0], "values", r"render.full_well_e must be positive"),
    ("render.full_well_e", ["bright"], "values", r"field 'render.full_well_e' must be a number"),
    ("render.vignetting", [1.5], "values", r"render.vignetting must be in \(0, 1\]"),
])
def test_render_sweep_errors_name_the_sweep_and_the_valid_choices(tmp_path, field, values, at, pattern):
    text = _text(sweeps=_noise_sweep(values, field))
    line = line_of(text, f'"{field}"' if at == "field" else "values =")
    with pytest.raises(ConfigError, match=rf"s.toml:{line}: sweeps\[0\] \(noise\): {pattern}"):
        load_suite(write_suite_file(tmp_path, text))


def test_render_sweep_rows_carry_the_sweep_field_and_value(tmp_path):
    from omnibench.bench.cache import Cache
    from omnibench.bench.runner import _task_identity, prepare_datasets

    suite = _suite(sweeps=_noise_sweep([1000.0]))  # points mode: no image is rendered
    data = prepare_datasets(suite, tmp_path / "run", Cache(None), lambda msg: None)
    d = next(d for d in data if d["entry"].sweep)
    assert d["dataset"].meta["render"]["realism"] == d["entry"].render
    context = {"dataset": d, "obs_mode": suite.observations[0], "obs": SimpleNamespace(dropped=[]), "obs_rmse": 0.5,
               "rays": None}
    row = _task_identity(suite, context, "ba-ucm", SimpleNamespace(model="ucm", solver="", criterion=""), 4)
    assert (row["rig"], row["sweep"], row["sweep_field"]) == ("noise:full_well_e=1000", "noise", "render.full_well_e")
    assert json.loads(row["sweep_value"]) == 1000.0


def test_photometric_suite_sweeps_the_full_well():
    suite = load_suite(REPO / "bench" / "suites" / "photometric.toml")
    swept = [r for r in suite.rigs if r.sweep and r.sweep["field"] == "render.full_well_e"]
    assert swept and all(r.render["full_well_e"] == r.sweep["value"] for r in swept)
    assert all({**r.render, "full_well_e": 0} == {**suite.spec["render"], "full_well_e": 0} for r in swept)


# -- dataset keys ------------------------------------------------------------------------------------
def test_a_rig_without_its_own_render_keys_its_datasets_as_before():
    suite = _suite(sweeps=_noise_sweep([1000.0]))
    target = load_target(suite.target)
    for entry in suite.rigs:
        if entry.render is None:
            for images in (False, True):
                assert _key(suite, entry, images=images) == old_dataset_key(
                    entry, target, suite.spec, pose_identity(suite.pose), 3, images)


def test_a_rigs_own_render_changes_its_dataset_key_only():
    plain, given = _suite(), _suite("[rigs.render]\ndefocus_sigma_px = 1.0\n")
    assert _key(given, given.rigs[0]) == _key(plain, plain.rigs[0])
    assert _key(given, given.rigs[1]) != _key(plain, plain.rigs[1])
    # the same realism as the suite's, given again: the same datasets
    same = _suite("[rigs.render]\ngamma = 2.2\n")
    assert same.rigs[1].render == same.spec["render"]
    assert _key(same, same.rigs[1]) == _key(plain, plain.rigs[1])


def test_render_sweep_rigs_key_by_their_value():
    suite = _suite(sweeps=_noise_sweep([20000.0, 1000.0]))
    text = suite_toml("r", seed=1, views=6, methods=["ba-ucm"], render=SUITE_RENDER,
                      rigs={"noise": {"rig": {"kind": "fisheye", "fov_deg": 190.0}}})
    base = parse_suite(tomllib.loads(text), text, "bench/suites/r.toml").rigs[0]  # the sweep's base rig, plain
    at_suite_value, at_other = [r for r in suite.rigs if r.sweep]
    assert _key(suite, at_suite_value) == _key(suite, base)  # 20000 e- is the suite's own full well
    assert _key(suite, at_other) != _key(suite, base)


def test_runner_renders_the_rigs_own_realism(tmp_path):
    from omnibench.bench.cache import Cache
    from omnibench.bench.runner import prepare_datasets

    suite = _suite("[rigs.render]\ndefocus_sigma_px = 1.0\n")
    out = prepare_datasets(suite, tmp_path / "run", Cache(None), lambda msg: None)
    by_rig = {d["entry"].name: d["dataset"] for d in out}
    assert by_rig["fish"].meta["render"]["realism"]["defocus_sigma_px"] == 1.0
    assert by_rig["hyper"].meta["render"]["realism"] == suite.spec["render"]
