"""Suite files: validated completely, errors name the file, line and valid choices."""

import pytest

from omnibench.bench.suite import load_suite
from omnibench.errors import ConfigError

from suite_text import suite_toml, write_suite_file

GOOD = suite_toml("t", seed=3, views=6, methods=["opencv-omnidir-ucm"])


def test_good_suite_loads(tmp_path):
    s = load_suite(write_suite_file(tmp_path, GOOD))
    assert s.name == "t" and s.methods == ["opencv-omnidir-ucm"]
    assert s.observations == [{"mode": "points", "sigma_px": 0.5}]
    assert s.rigs[0].rig.kind == "hypercatadioptric"
    assert s.spec["heldout_fraction"] == 0.25  # default filled


def test_quick_suite_loads():
    from pathlib import Path

    s = load_suite(Path(__file__).parent.parent / "bench" / "suites" / "quick.toml")
    assert [r.name for r in s.rigs] == ["hyper-central", "hyper-misaligned", "fisheye-180"]
    assert not s.rigs[1].rig.central


@pytest.mark.parametrize(
    "old,new,line,pattern",
    [
        ('methods = ["opencv-omnidir-ucm"]', 'methods = ["opencv-omnidr"]', 5,
         r"s.toml:5: unknown method 'opencv-omnidr'; valid: .*opencv-fisheye.*opencv-omnidir"),
        ('kind = "hypercatadioptric"', 'kind = "hyperbolic"', 14,
         r"s.toml:14: unknown rig kind 'hyperbolic'; valid: .*fisheye, hypercatadioptric, .*paracatadioptric"),
        ('seed = 3', 'seed = 3\nsed = 4', 4, r"s.toml:4: unknown field 'suite.sed'; valid: .*seed"),
        ('mode = "points"', 'mode = "pixels"', 8, r"s.toml:8: .*'pixels' is not one of: points, images"),
        ('kind = "hypercatadioptric"', 'kind = "hypercatadioptric"\nrim_radius = "big"', 15,
         r"s.toml:15: field 'rim_radius' must be a number"),
        ('kind = "hypercatadioptric"', 'kind = "hypercatadioptric"\n[rigs.rig.camera]\nfz = 3.0', 16,
         r"s.toml:16: unknown field 'camera.fz'; valid: cx, cy, fx, fy, height, width"),
        ('views = 6', 'views = 1', 4, r"s.toml:4: suite.views must be at least 2"),
    ],
)
def test_errors_name_file_line_and_choices(tmp_path, old, new, line, pattern):
    assert old in GOOD
    with pytest.raises(ConfigError, match=pattern):
        load_suite(write_suite_file(tmp_path, GOOD.replace(old, new)))


def test_rig_by_path_relative_to_suite(tmp_path):
    (tmp_path / "rigs").mkdir()
    (tmp_path / "rigs" / "f.toml").write_text('[rig]\nkind = "fisheye"\nfov_deg = 190.0\n')
    text = GOOD.replace('[rigs.rig]\nkind = "hypercatadioptric"\n', 'file = "rigs/f.toml"\n')
    s = load_suite(write_suite_file(tmp_path, text))
    assert s.rigs[0].rig.spec["fov_deg"] == 190.0
    (tmp_path / "rigs" / "f.toml").write_text('[rig]\nkind = "fisheye"\nfov_deg = 390.0\n')
    with pytest.raises(ConfigError, match=r"f.toml.*fov_deg must be in \(0, 240\]"):
        load_suite(write_suite_file(tmp_path, text))


def test_malformed_toml_names_the_file(tmp_path):
    with pytest.raises(ConfigError, match=r"s.toml: malformed TOML"):
        load_suite(write_suite_file(tmp_path, GOOD + "\n[suite\n"))


def test_a_rig_entry_can_bring_its_own_target(tmp_path):
    text = GOOD + '[rigs.target]\nkind = "corner-cube"\ninner_corners = [5, 5]\n'
    s = load_suite(write_suite_file(tmp_path, text))
    assert s.rigs[0].target["kind"] == "corner-cube" and s.rigs[0].target["inner_corners"] == [5, 5]
    assert s.target["kind"] == "chessboard"  # the suite's own target is unchanged
    with pytest.raises(ConfigError, match=r"s.toml:.*target kind"):
        load_suite(write_suite_file(tmp_path, GOOD + '[rigs.target]\nkind = "cube"\n'))


def test_restricting_away_the_unwarp_rig_turns_the_unwarp_step_off():
    from pathlib import Path

    from omnibench.bench.suite import restrict

    paper = load_suite(Path(__file__).resolve().parents[1] / "bench" / "suites" / "paper.toml")
    unwarp = paper.spec["unwarp"]
    assert unwarp["rig"] == "hyper-jeng-tsai-2008" and unwarp["central"]
    assert restrict(paper, ["para-central"], None).spec["unwarp"]["rig"] == ""
    assert restrict(paper, None, ["opencv-omnidir"]).spec["unwarp"]["rig"] == ""  # without its non-central method
    kept = restrict(paper, [unwarp["rig"]], [unwarp["noncentral"], unwarp["central"][0]]).spec["unwarp"]
    assert kept["rig"] == unwarp["rig"] and kept["central"] == [unwarp["central"][0]]
    assert paper.spec["unwarp"] == unwarp  # the suite itself is untouched
    assert restrict(paper).spec["unwarp"] == unwarp
