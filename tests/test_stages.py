"""The Monte-Carlo and seeds stages of the runner, failure stages, and their suite fields (issue 15)."""

import pickle

import pytest

from omnibench.bench.cache import Cache
from omnibench.bench.runner import failure_stage, plan_tasks, prepare_datasets, run_suite
from omnibench.bench.suite import load_suite, restrict
from omnibench.errors import FAILURE_STAGES, CalibrationFailed, ConfigError

from suite_text import suite_toml, write_suite_file

MC = {"enabled": True, "seeds": 3, "sigma_px": 0.5, "methods": ["ba-ucm"], "grid_step_px": 64}
SEEDS = {"enabled": True, "seeds": 2, "sigma_px": 0.25}
STAGES = suite_toml("stages", seed=11, views=8, methods=["ba-ucm"], montecarlo=MC, seeds=SEEDS)


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    root = tmp_path_factory.mktemp("stages")
    suite = load_suite(write_suite_file(root, STAGES))
    df = run_suite(suite, root / "out", quiet=True, cache_dir=root / "cache")
    return root, suite, df


def test_montecarlo_rows_are_noise_draws_of_the_main_split_and_one_exact_reference(run):
    _, _, df = run
    main = df[df.split == "main"].iloc[0]
    mc = df[df.split == "montecarlo"].sort_values("cv_subset")
    assert mc.cv_subset.tolist() == [-1, 0, 1, 2]
    assert (mc.obs_mode == "points").all() and (mc.status == "ok").all(), mc.reason.tolist()
    assert mc.sigma_px.tolist() == [0.0, 0.5, 0.5, 0.5]
    # the same views as the main split: its training views, its dataset
    assert (mc.train_view_ids == main.train_view_ids).all() and (mc.cv_train_views == main.cv_train_views).all()
    assert (mc.dataset_seed == main.dataset_seed).all()
    ref, draws = mc.iloc[0], mc.iloc[1:]
    assert ref.obs_rmse_px == 0.0 and ref.rmse_train_px < 1e-6  # exact points: the model fits exactly
    assert draws.obs_rmse_px.between(0.55, 0.85).all()  # 0.5 px per axis: sqrt(2) 0.5 = 0.71 px RMS distance
    assert draws.rmse_train_px.nunique() == 3  # three different noise draws
    assert (mc.failure_stage == "").all()


def test_seeds_rows_are_new_view_sets_with_their_own_datasets(run):
    root, _, df = run
    main = df[df.split == "main"].iloc[0]
    seeds = df[df.split == "seeds"].sort_values("cv_subset")
    assert seeds.cv_subset.tolist() == [0, 1]
    assert (seeds.sigma_px == 0.25).all() and (seeds.obs_mode == "points").all()
    assert seeds.dataset_seed.nunique() == 2 and main.dataset_seed not in set(seeds.dataset_seed)
    assert (seeds.status == "ok").all(), seeds.reason.tolist()
    for k in (0, 1):
        assert (root / "out" / "datasets" / f"hyper-seed{k}" / "dataset.json").is_file()
        assert not (root / "out" / "datasets" / f"hyper-seed{k}" / "images").exists()  # points only


def test_stage_payloads_and_cache_keys(run):
    """Main rows ask for the 16 px uncertainty map, Monte-Carlo rows for their grid and the training poses,
    seeds rows for none; the uncertainty request is part of every calibration's cache key."""
    root, suite, _ = run
    cache = Cache(root / "cache")
    tasks = plan_tasks(suite, prepare_datasets(suite, root / "again", cache, print), cache, print)
    by_split = {}
    for t in tasks:
        by_split.setdefault(t["ident"]["split"], []).append(t)
    assert {s: len(v) for s, v in by_split.items()} == {"main": 1, "montecarlo": 4, "seeds": 2}
    assert by_split["main"][0]["payload"]["uncertainty"] == {"grid_step": 16, "poses": False}
    assert by_split["main"][0]["payload"]["maps"] is True
    for t in by_split["montecarlo"]:
        p = t["payload"]
        assert p["uncertainty"] == {"grid_step": 64, "poses": True} and not p["maps"] and not p["diff"]
    assert all(t["payload"]["uncertainty"] is None and not t["payload"]["maps"] for t in by_split["seeds"])
    assert len({t["calib_key"] for t in tasks}) == len({t["task_id"] for t in tasks}) == len(tasks)
    # a different Monte-Carlo grid is a different calibration row: a new key
    other = load_suite(write_suite_file(root, STAGES.replace("grid_step_px = 64", "grid_step_px = 32"), "o.toml"))
    keys = {t["calib_key"] for t in plan_tasks(other, prepare_datasets(other, root / "o", cache, print), cache,
                                               print) if t["ident"]["split"] == "montecarlo"}
    assert not keys & {t["calib_key"] for t in by_split["montecarlo"]}


def test_failure_stage_of_rows_that_fail_on_data_and_are_skipped(tmp_path):
    """2 training views for a 3-view method: "data" in every split; a method lacking its prior: "skipped"."""
    text = suite_toml("fail", seed=3, views=4, heldout_fraction=0.5, methods=["ba-kannala-brandt", "jeng-tsai-2008"],
                      rigs={"fish": {"rig": {"kind": "fisheye", "fov_deg": 170.0}}},
                      montecarlo={**MC, "seeds": 1, "methods": []}, seeds={**SEEDS, "seeds": 1})
    df = run_suite(load_suite(write_suite_file(tmp_path, text)), tmp_path / "out", quiet=True,
                   cache_dir=tmp_path / "cache")
    assert set(df.split) == {"main", "montecarlo", "seeds"}
    ba, jt = df[df.method == "ba-kannala-brandt"], df[df.method == "jeng-tsai-2008"]
    assert (ba.status == "failed").all() and (ba.failure_stage == "data").all()
    assert (jt.status == "skipped").all() and (jt.failure_stage == "skipped").all()
    assert set(df.failure_stage) <= set(FAILURE_STAGES)


def test_calibration_failed_carries_its_stage():
    e = CalibrationFailed("no start")
    assert e.stage == "optimisation"  # the documented default
    e = pickle.loads(pickle.dumps(CalibrationFailed("no start", stage="initialisation")))
    assert (e.reason, e.stage) == ("no start", "initialisation")
    with pytest.raises(ValueError, match="valid: data, initialisation"):
        CalibrationFailed("x", stage="later")


@pytest.mark.parametrize("result,stage", [
    ({"status": "ok"}, ""),
    ({"status": "failed", "failure_stage": "sanity"}, "sanity"),
    ({"status": "failed"}, "optimisation"),
    ({"status": "skipped"}, "skipped"),
    ({"status": "timeout"}, "timeout"),
    ({"status": "error"}, "error"),
])
def test_failure_stage_from_the_result(result, stage):
    assert failure_stage(result) == stage


@pytest.mark.parametrize("stage,what", [("montecarlo", "rigs"), ("montecarlo", "methods"), ("seeds", "rigs"),
                                        ("seeds", "methods")])
def test_stage_filters_must_name_the_suite_rigs_and_methods(tmp_path, stage, what):
    tables = {"montecarlo": dict(MC), "seeds": dict(SEEDS)}
    tables[stage][what] = ["nope"]
    text = suite_toml("bad", seed=1, views=8, methods=["ba-ucm", "ba-mei"], **tables)
    valid = "hyper" if what == "rigs" else "ba-ucm, ba-mei"
    with pytest.raises(ConfigError, match=rf"s.toml:\d+: suite.{stage}.{what}: unknown name 'nope'; valid: {valid}"):
        load_suite(write_suite_file(tmp_path, text))


def test_restricting_away_a_stage_rig_or_method_turns_the_stage_off(tmp_path):
    rigs = {"hyper": {"rig": {"kind": "hypercatadioptric"}}, "fish": {"rig": {"kind": "fisheye"}}}
    text = suite_toml("r", seed=1, views=8, methods=["ba-ucm", "ba-mei"], rigs=rigs,
                      montecarlo={**MC, "rigs": ["hyper"]}, seeds={**SEEDS, "methods": ["ba-mei", "ba-ucm"]})
    suite = load_suite(write_suite_file(tmp_path, text))
    assert not restrict(suite, rigs=["fish"]).spec["montecarlo"]["enabled"]
    assert restrict(suite, rigs=["hyper"]).spec["montecarlo"]["enabled"]
    kept = restrict(suite, methods=["ba-mei"])
    assert kept.spec["seeds"]["enabled"] and kept.spec["seeds"]["methods"] == ["ba-mei"]
    assert not kept.spec["montecarlo"]["enabled"]  # its one method is gone
