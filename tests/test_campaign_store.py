"""The campaign store on disk (issue 26, item 9): a part that does not read back (truncated,
empty, not Parquet) is set aside on ``--resume`` with a warning naming it and its runs are
flown again, to the table of an uninterrupted campaign; parts and ``campaign.json`` are
fsynced (the file, then its folder) before ``campaign.json`` counts their runs."""
import json
import os
import shutil
from pathlib import Path

import pytest

from fwmav_cosim.campaign.store import RunStore, read_parquet_rows, table_schema

COLUMNS = ["index", "x", "status", "message", "end_time", "failed_fmu", "wall_time_s"]
RUNS = 6


def _identity():
    return dict(scenario="store_test", fingerprint="f" * 64, runs=RUNS, seed=0,
                parameters=["x"], columns=COLUMNS)


def _schema():
    return table_schema(COLUMNS, {"x": "m", "end_time": "s"})


def _row(i):
    return dict(index=i, x=0.5 * i, status="completed", message="", end_time=1.0,
                failed_fmu=None, wall_time_s=0.01)


def _store(target, resume=False):
    return RunStore(target, _identity(), _schema(), resume, flush_seconds=0.0)


def _two_sessions(target):
    """Runs 0-2 in one part, 3-4 in another (run 5 not flown), the campaign unfinished."""
    store = _store(target)
    store.begin()
    for i in range(3):
        store.add(_row(i))
    store.flush(force=True)
    for i in (3, 4):
        store.add(_row(i))
    store.flush(force=True)
    store.finish_session(1.0, 1, True, False)
    return sorted((target / "parts").glob("part-*.parquet"))


def _truncate(path):
    data = path.read_bytes()
    path.write_bytes(data[:len(data) // 2])


def _empty(path):
    path.write_bytes(b"")


def _garbage(path):
    path.write_bytes(os.urandom(1) + b"not a parquet file at all \xff\xfe" * 20)


CORRUPTIONS = dict(truncated=_truncate, empty=_empty, garbage=_garbage)


@pytest.mark.parametrize("how", list(CORRUPTIONS))
def test_resume_sets_an_unreadable_part_aside(tmp_path, how, capsys):
    target = tmp_path / "store_test_montecarlo"
    first, second = _two_sessions(target)
    CORRUPTIONS[how](second)
    capsys.readouterr()
    store = _store(target, resume=True)             # raised ArrowInvalid before
    err = capsys.readouterr().err
    assert list(store.done) == [True, True, True, False, False, False]
    assert not second.exists()
    aside = second.with_name(second.name + ".corrupt")
    assert aside.is_file()
    assert f"warning: {second}" in err and "does not read back" in err
    assert aside.name in err and "flown again" in err
    assert len(err.strip().splitlines()) == 1
    assert store.set_aside[0]["part"] == aside.name and store.set_aside[0]["reason"]
    store.begin()
    for i in (3, 4, 5):
        store.add(_row(i))
    store.finish_session(1.0, 1, False, True)
    assert [r["index"] for r in store.read_rows()] == list(range(RUNS))
    state = json.loads((target / "campaign.json").read_text())
    assert state["complete"] is True
    assert state["sessions"][1]["set_aside"] == store.set_aside
    # a second resume finds every part readable: nothing more is set aside
    again = _store(target, resume=True)
    assert again.n_done == RUNS and again.set_aside == []
    assert capsys.readouterr().err == ""


def test_fsync_the_part_then_its_folder_before_the_manifest_counts_it(tmp_path, monkeypatch):
    target = tmp_path / "store_test_montecarlo"
    events = []
    real_fsync, real_replace = os.fsync, os.replace

    def fsync(fd):
        events.append(("fsync", os.readlink(f"/proc/self/fd/{fd}")))
        return real_fsync(fd)

    def replace(src, dst):
        src, dst = Path(src), Path(dst)
        if dst.name == "campaign.json":
            events.append(("manifest", json.loads(src.read_text())["sessions"][-1]["runs"]))
        else:
            events.append(("replace", str(dst)))
        return real_replace(src, dst)

    monkeypatch.setattr(os, "fsync", fsync)
    monkeypatch.setattr(os, "replace", replace)
    if not Path("/proc/self/fd").is_dir():
        pytest.skip("needs /proc/self/fd to name the fsynced files")
    store = _store(target)
    store.begin()
    for i in range(3):
        store.add(_row(i))
    store.flush(force=True)
    store.add(_row(3))
    store.flush(force=True)
    store.finish_session(1.0, 1, False, False)
    parts = sorted((target / "parts").glob("part-*.parquet"))
    assert len(parts) == 2
    target_s, parts_s = str(target.resolve()), str((target / "parts").resolve())
    for n_before, part in zip((3, 4), parts):
        part_s = str(part.resolve())
        tmp_fsync = events.index(("fsync", part_s + ".tmp"))        # the file's bytes
        renamed = events.index(("replace", part_s))
        folder = events.index(("fsync", parts_s), renamed)           # then its name
        counted = events.index(("manifest", n_before))               # then it counts
        assert tmp_fsync < renamed < folder < counted, events
    # the manifest itself: its file, then the campaign folder, each time it is written
    manifests = [k for k, e in enumerate(events) if e[0] == "manifest"]
    assert len(manifests) >= 3
    for k in manifests:
        assert events[k - 1] == ("fsync", target_s + "/campaign.json.tmp"), events
        assert events[k + 1] == ("fsync", target_s), events
    # no run counts before its part is durable
    done = 0
    for k, e in enumerate(events):
        if e[0] == "replace" and e[1].endswith(".parquet"):
            assert events[k + 1] == ("fsync", parts_s)
            done += len(read_parquet_rows(e[1])[0])
        if e[0] == "manifest":
            assert e[1] <= done


# -- a real campaign: the resumed table equals the uninterrupted one --------------------

from montecarlo_fixtures import gust_loop_toml, requires_real_fmus  # noqa: E402

MONTECARLO = """
[montecarlo]
seed = 11
[montecarlo.parameters]
"plant.mass" = { dist = "uniform", low = -1e-3, high = 2e-3 }
"wind.amplitude_x" = { dist = "uniform", low = 0.0, high = 0.5 }
"""
MC_RUNS = 16


def _command(path, out, *extra):
    return ["montecarlo", str(path), "--runs", str(MC_RUNS), "--workers", "1", "--out",
            str(out), "--no-plots", "--quiet", "--batch-size", "2", *extra]


def _strip(rows):
    return [{k: v for k, v in r.items() if k != "wall_time_s"} for r in rows]


@pytest.fixture(scope="module")
def campaign(tmp_path_factory):
    """(scenario file, the uninterrupted table, a finished campaign folder of 3+ parts)."""
    from fwmav_cosim.cli import main
    from fwmav_cosim.campaign.montecarlo import run_montecarlo
    from fwmav_cosim.scenario import load_scenario
    base = tmp_path_factory.mktemp("store_campaign")
    path = base / "mc.toml"
    path.write_text(gust_loop_toml("mc_store", 1.0) + MONTECARLO)
    assert main(_command(path, base / "reference")) in (0, 1)
    reference = read_parquet_rows(base / "reference" / "mc_store_montecarlo" /
                                  "runs.parquet")[0]
    assert len(reference) == MC_RUNS
    assert {r["status"] for r in reference} >= {"completed", "failed"}
    # many parts: every batch of two is written at once
    run_montecarlo(load_scenario(path), runs=MC_RUNS, workers=1, progress=False,
                   out_dir=base / "parts", batch_size=2, flush_seconds=0.01)
    folder = base / "parts" / "mc_store_montecarlo"
    assert len(list((folder / "parts").glob("part-*.parquet"))) >= 3
    return path, reference, folder


@requires_real_fmus
@pytest.mark.parametrize("how", list(CORRUPTIONS))
def test_resume_reflies_the_runs_of_a_bad_part_to_the_uninterrupted_table(
        campaign, tmp_path, how, capsys):
    from fwmav_cosim.cli import main
    import pyarrow.parquet as pq
    path, reference, folder = campaign
    target = tmp_path / "mc_store_montecarlo"
    shutil.copytree(folder, target)
    state = json.loads((target / "campaign.json").read_text())
    state["complete"] = False                       # as if the machine went down
    (target / "campaign.json").write_text(json.dumps(state))
    parts = sorted((target / "parts").glob("part-*.parquet"))
    bad = parts[len(parts) // 2]
    lost = pq.read_table(bad).column("index").to_pylist()
    assert lost
    CORRUPTIONS[how](bad)
    capsys.readouterr()
    code = main(_command(path, tmp_path, "--resume"))
    err = capsys.readouterr().err
    assert code in (0, 1), err[-3000:]
    assert "Traceback" not in err
    assert f"warning: {bad}" in err and f"{bad.name}.corrupt" in err
    assert (bad.parent / f"{bad.name}.corrupt").is_file() and not bad.exists()
    resumed = read_parquet_rows(target / "runs.parquet")[0]
    assert _strip(resumed) == _strip(reference)     # row for row, bit for bit
    state = json.loads((target / "campaign.json").read_text())
    assert state["complete"] is True
    assert state["sessions"][-1]["runs"] == len(lost)   # only the bad part's runs flew
    assert state["sessions"][-1]["set_aside"][0]["part"] == f"{bad.name}.corrupt"
