"""Growth series, rates and band alerts over a data directory of synthetic scans (growing,
stopped, failed), `rig growth` and `rig report`, and the report in headless Chromium."""

from __future__ import annotations

import datetime as dt
import json
import re
import shutil
import subprocess
import tempfile
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner
from synthetic import tray_and_cylinder, write_recon

from rig.analysis.growth import plant_series, series_csv
from rig.analysis.report import build_report
from rig.analysis.scans import find_scans, night_of
from rig.analysis.settings import load_growth_bands
from rig.cli import main

SITES = {"plant1": (1.2, 0.7, 0.0), "plant2": (0.75, 0.7, 0.0), "plant3": (1.65, 0.7, 0.0)}
NIGHTS = 5


def _stack(data, plant, k, radius, height, seed):
    pts, cols = tray_and_cylinder(np.random.default_rng(seed), SITES[plant], radius, height, n_plant=1500, n_tray=2000)
    when = dt.datetime(2026, 12, 1, 2, 0, tzinfo=dt.timezone.utc) + dt.timedelta(days=k)
    return write_recon(data / "stacks" / f"{when:%Y%m%dT%H%M%SZ}-{plant}-circle15deg", pts, cols, plant,
                       f"{when:%Y-%m-%dT%H:%M:%SZ}")


@pytest.fixture(scope="module")
def data_dir(tmp_path_factory):
    data = tmp_path_factory.mktemp("data")
    for k in range(NIGHTS):
        _stack(data, "plant1", k, 0.04 * 1.08 ** k, 0.05 * 1.1 ** k, 10 + k)  # grows 8-10 %/day
        growth = min(k, 2)  # plant2 stops growing after the third night
        _stack(data, "plant2", k, 0.04 * 1.08 ** growth, 0.05 * 1.1 ** growth, 20 + k)
        if k < 3:
            _stack(data, "plant3", k, 0.04, 0.05 * 1.1 ** k, 30 + k)
    # night 4: plant3's capture stopped on a fault, night 5: its reconstruction came out empty
    bad = data / "stacks" / "20261204T020000Z-plant3-circle15deg"
    bad.mkdir(parents=True)
    (bad / "manifest.json").write_text(json.dumps({"format": "rig-stack", "version": 1, "plant_id": "plant3", "status": "incomplete",
                                                   "incomplete_reason": "winch Y timed out at shot 17",
                                                   "created_utc": "2026-12-04T02:00:00Z", "rig": {"name": "sim-bed-1"}}))
    write_recon(data / "stacks" / "20261205T020000Z-plant3-circle15deg", np.zeros((0, 3)), np.zeros((0, 3), np.uint8),
                "plant3", "2026-12-05T02:00:00Z")
    return data


def test_night_boundary():
    assert night_of("2026-12-02T02:00:00Z") == dt.date(2026, 12, 1)
    assert night_of("2026-12-01T22:00:00Z") == dt.date(2026, 12, 1)
    assert night_of("2026-12-02T13:00:00Z") == dt.date(2026, 12, 2)


def test_series_rates_and_alerts(data_dir):
    bands = load_growth_bands()
    scans = find_scans(data_dir)
    assert len(scans) == 2 * NIGHTS + 5
    grow = plant_series(scans, "plant1", bands)
    assert len(grow.points) == NIGHTS and all(p.scan.status == "ok" for p in grow.points)
    assert grow.rates_per_day["height"] == pytest.approx(np.log(1.1), abs=0.02)
    assert grow.rates_per_day["hull_volume"] == pytest.approx(np.log(1.1 * 1.08 ** 2), abs=0.05)
    assert grow.alerts == ()
    stopped = plant_series(scans, "plant2", bands)
    assert abs(stopped.rates_per_day["height"]) < 0.01
    assert {a.metric for a in stopped.alerts} == {"height", "hull_volume"}
    assert "below the band" in stopped.alerts[0].message
    failing = plant_series(scans, "plant3", bands)
    assert [p.scan.status for p in failing.points] == ["ok", "ok", "ok", "failed", "failed"]
    assert "winch Y timed out" in failing.points[3].scan.reason
    assert "0 points" in failing.points[4].scan.reason
    assert failing.alerts[0].metric == "scan"
    rows = series_csv(grow).splitlines()
    assert rows[0].startswith("night,created_utc,status,reason,height_m,projected_area_m^2,hull_volume_m^3")
    assert len(rows) == NIGHTS + 1 and rows[1].startswith("2026-11-30,")  # 02:00 UTC belongs to the night before


def test_bed_band_flags_a_plant_far_below_its_neighbours(data_dir, tmp_path):
    data = tmp_path / "d"
    shutil.copytree(data_dir, data)
    for plant, h in (("plant1", 0.1), ("plant2", 0.1), ("plant3", 0.04)):
        _stack(data, plant, 9, 0.05, h, 40)
    p3 = plant_series(find_scans(data), "plant3", load_growth_bands())
    assert any("below the bed's median" in a.message for a in p3.alerts)


def test_unreadable_reconstruction_is_a_failed_scan(tmp_path):
    recon = _stack(tmp_path, "plant1", 0, 0.04, 0.05, 1)
    (recon / "points.ply").write_bytes(b"ply\nformat ascii 1.0\nelement vertex 3\nproperty float x\nend_header\n1\n")
    (scan,) = find_scans(tmp_path)
    assert scan.status == "failed" and "points.ply" in scan.reason and "PLY" in scan.reason
    result = build_report(tmp_path, tmp_path / "report")
    assert result.num_failed == 1 and "points.ply" in result.nights[scan.night].read_text()


def test_growth_cli_prints_and_writes(data_dir, tmp_path):
    r = CliRunner().invoke(main, ["growth", "plant2", "--data-dir", str(data_dir), "--out", str(tmp_path)])
    assert r.exit_code == 0, r.output
    assert "ALERT plant2" in r.output and "2026-11-30" in r.output
    assert (tmp_path / "plant2_growth.csv").read_text().count("\n") == NIGHTS + 1
    assert (tmp_path / "plant2_growth.png").stat().st_size > 5000
    r = CliRunner().invoke(main, ["growth", "plant9", "--data-dir", str(data_dir)])
    assert r.exit_code == 2 and "rig: error: no scans of plant 'plant9'" in r.output
    bad = tmp_path / "bands.yaml"
    bad.write_text("beds:\n  default:\n    metrics:\n      hieght: {min_rate_per_day: 0.1}\n")
    r = CliRunner().invoke(main, ["growth", "plant2", "--data-dir", str(data_dir), "--bands", str(bad)])
    assert r.exit_code == 2 and "bands.yaml" in r.output and "hieght" in r.output


def test_report_pages(data_dir, tmp_path):
    result = build_report(data_dir, tmp_path / "report")
    assert result.num_scans == 2 * NIGHTS + 5 and result.num_failed == 2
    assert len(result.nights) == NIGHTS
    index = result.index.read_text()
    assert "plant2" in index and "below the band" in index and "failed" in index
    page = result.nights[dt.date(2026, 12, 3)].read_text()
    assert "winch Y timed out at shot 17" in page and "Failed scan" in page
    for src in re.findall(r'<img src="([^"]+)"', index + page):
        assert (tmp_path / "report" / src).stat().st_size > 1000, src
    assert "http://" not in page and "https://" not in page
    r = CliRunner().invoke(main, ["report", "--data-dir", str(data_dir), "-o", str(tmp_path / "one"), "--night", "2026-12-01"])
    assert r.exit_code == 0, r.output
    assert (tmp_path / "one" / "night-2026-12-01.html").is_file() and (tmp_path / "one" / "index.html").is_file()
    assert not (tmp_path / "one" / "night-2026-12-02.html").exists()


def _chromium() -> str | None:
    return shutil.which("chromium") or shutil.which("chromium-browser")


CHROMIUM_FLAGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-background-networking",
                  "--disable-component-update", "--disable-sync", "--no-first-run"]


@pytest.mark.skipif(_chromium() is None, reason="headless check needs Debian's chromium package (apt-get install chromium)")
def test_report_opens_in_headless_chromium(data_dir, tmp_path):
    result = build_report(data_dir, tmp_path / "report")
    for page in (result.index, result.nights[dt.date(2026, 12, 3)]):
        with tempfile.TemporaryDirectory() as profile:
            shot = tmp_path / f"{page.stem}.png"
            subprocess.run([_chromium(), *CHROMIUM_FLAGS, f"--user-data-dir={profile}", f"--screenshot={shot}",
                            "--window-size=1280,2000", page.as_uri()], check=True, capture_output=True, timeout=120)
            assert shot.stat().st_size > 10000
        with tempfile.TemporaryDirectory() as profile:
            dom = subprocess.run([_chromium(), *CHROMIUM_FLAGS, f"--user-data-dir={profile}", "--virtual-time-budget=5000",
                                  "--dump-dom", page.as_uri()], check=True, capture_output=True, text=True, timeout=120).stdout
        imgs = re.findall(r"<img [^>]*>", dom)
        assert len(imgs) >= (1 if page == result.index else 3), dom[:500]
        assert all('data-loaded="1"' in tag for tag in imgs), [t for t in imgs if 'data-loaded="1"' not in t]
        assert f'data-images="{len(imgs)}/{len(imgs)}"' in dom


def test_damaged_manifests_and_analyses_are_failed_scans_not_a_failed_report(tmp_path):
    """One hand-edited or damaged file is that scan's failure with its reason; it ended the whole
    nightly report in a traceback (a manifest's rig "x", an analysis' metrics [1] or value "abc")."""
    data = tmp_path / "data"
    good = _stack(data, "plant1", 0, 0.04, 0.05, 10).parent  # the stack (its reconstruction is returned)
    edits = {
        "rig-x": ("manifest.json", lambda m: {**m, "rig": "x"}, "damaged stack: .*rig: expected an object or null"),
        "created": ("manifest.json", lambda m: {**m, "created_utc": 12345}, "created_utc: expected a string, got 12345"),
        "plant-list": ("analysis/analysis.json", lambda a: {**a, "plant": [1, 2]}, r"damaged analysis .*: plant: expected an object"),
        "metrics-list": ("analysis/analysis.json", lambda a: {**a, "plant": {**a["plant"], "metrics": [1]}},
                         r"plant.metrics: expected an object, got \[1\]"),
        "value-text": ("analysis/analysis.json",
                       lambda a: {**a, "plant": {**a["plant"], "metrics": {"height": {"value": "abc", "unit": "m"}}}},
                       r"plant.metrics.height.value: expected a number or null, got 'abc'"),
        "no-unit": ("analysis/analysis.json",
                    lambda a: {**a, "plant": {**a["plant"], "metrics": {"height": {"value": 0.1}}}},
                    r"plant.metrics.height.unit: expected a unit, got None"),
    }
    find_scans(data)  # analyses the good stack once (analysis.json written)
    for k, (name, (file, change, _)) in enumerate(edits.items()):
        copy = data / "stacks" / f"{good.name}-{name}"
        shutil.copytree(good, copy)
        where = copy / file if file == "manifest.json" else copy / "reconstruction" / file
        where.write_text(json.dumps(change(json.loads(where.read_text()))))
        report = copy / "reconstruction" / "report.json"
        if report.is_file():
            report.write_text(json.dumps({**json.loads(report.read_text()), "input": {"source": str(copy)}}))
    scans = {Path(s.key).name if s.stack_dir is not None else s.key: s for s in find_scans(data)}
    assert scans[good.name].status == "ok"
    for name, (_, _, message) in edits.items():
        scan = scans[f"{good.name}-{name}"]
        assert scan.status == "failed" and re.search(message, scan.reason), (name, scan.reason)
    assert build_report(data, tmp_path / "html").num_scans == len(edits) + 1


def test_a_grass_analysis_of_a_plant_reconstruction_keeps_the_plant_metrics(tmp_path):
    """`rig analyze grass` on a plant's reconstruction rewrote analysis.json with plant: null, and
    the night's growth point went n/a."""
    recon = _stack(tmp_path / "data", "plant1", 0, 0.04, 0.05, 10)
    r = CliRunner().invoke(main, ["analyze", "plant", str(recon)])
    assert r.exit_code == 0, r.output
    plant = json.loads((recon / "analysis" / "analysis.json").read_text())["plant"]
    assert plant["metrics"]["height"]["value"] > 0
    r = CliRunner().invoke(main, ["analyze", "grass", str(recon)])
    doc = json.loads((recon / "analysis" / "analysis.json").read_text())
    assert doc["plant"] == plant and doc["grass"] is not None, r.output
    (scan,) = find_scans(tmp_path / "data")
    assert scan.metrics["height"] == plant["metrics"]["height"]["value"]


def test_the_report_gives_the_queues_reason_for_a_stack_not_reconstructed(tmp_path):
    """A stack whose job died (its reconstruction registered nothing) was on the page only as 'the
    stack was not reconstructed': the reason was in `rig queue show`, not in the report."""
    from rig.jobs.pipeline import STACK_KIND, stack_job_key
    from rig.jobs.queue import JobQueue

    dead, waiting, plain = (tmp_path / "stacks" / f"2026120{k}T020000Z-plant1-circle15deg" for k in (1, 2, 3))
    for k, stack in enumerate((dead, waiting, plain)):
        shutil.rmtree(write_recon(stack, np.zeros((0, 3)), np.zeros((0, 3), np.uint8), "plant1", f"2026-12-0{k + 1}T02:00:00Z"))
    with JobQueue.for_data_dir(tmp_path) as queue:
        queue.add(STACK_KIND.name, stack_job_key(dead), {})
        queue.add(STACK_KIND.name, stack_job_key(waiting), {})
        claim = queue.claim("test", 60.0)
        queue.fail(claim, "no image was registered: 0012.png not registered: 3 inliers < 15", permanent=True)
    r = CliRunner().invoke(main, ["report", "--data-dir", str(tmp_path), "-o", str(tmp_path / "report")])
    assert r.exit_code == 0, r.output
    # a scan at 02:00 UTC belongs to the night that began the day before (nights start at 12:00 UTC)
    text = {day: (tmp_path / "report" / f"night-{day}.html").read_text() for day in ("2026-11-30", "2026-12-01", "2026-12-02")}
    assert "the reconstruction failed for good (job 1, attempt 1): no image was registered: 0012.png not registered: " \
           "3 inliers &lt; 15; `rig queue retry 1` queues it again" in text["2026-11-30"], text["2026-11-30"]
    assert "queued for reconstruction (job 2), not yet reconstructed" in text["2026-12-01"]
    assert "the stack was not reconstructed" in text["2026-12-02"]  # no job: nothing more to say


def test_a_moved_data_directory_keeps_each_stack_with_its_reconstruction(tmp_path):
    """report.json names the stack by the path it had when it was reconstructed: once the data
    directory was moved (a new disk, a backup restored, a copy on a laptop) every stack was a
    failed scan 'not reconstructed' and its reconstruction a second, stand-alone scan."""
    old = tmp_path / "old"
    pts, cols = tray_and_cylinder(np.random.default_rng(1), SITES["plant1"], 0.04, 0.05, n_plant=1500, n_tray=2000)
    write_recon(old / "stacks" / "s1", pts, cols, "plant1", "2026-12-01T02:00:00Z")
    shutil.move(old, tmp_path / "new")
    (scan,) = find_scans(tmp_path / "new")
    assert scan.status == "ok" and scan.plant_id == "plant1", scan.reason
    assert scan.stack_dir == (tmp_path / "new" / "stacks" / "s1").resolve()
    assert scan.recon_dir == tmp_path / "new" / "stacks" / "s1" / "reconstruction"
    assert scan.metrics["height"] == pytest.approx(0.05, abs=0.01)
def test_a_night_without_pose_priors_is_left_out_of_a_metric_series(tmp_path):
    for plant, nights in (("plant1", range(4)), ("plant2", range(2))):
        for k in nights:  # plant1's last night lost its priors (unitless, at 4x the scale), plant2 never had any
            pts, cols = tray_and_cylinder(np.random.default_rng(k), SITES[plant], 0.04, 0.05 * 1.1 ** k, n_plant=1500,
                                          n_tray=2000)
            when = dt.datetime(2026, 12, 1, 2, 0, tzinfo=dt.timezone.utc) + dt.timedelta(days=k)
            metric = plant == "plant1" and k != 3
            write_recon(tmp_path / f"{plant}-{k}", pts * (1.0 if metric else 4.0 + k), cols, plant,
                        f"{when:%Y-%m-%dT%H:%M:%SZ}", priors=metric)
    scans = find_scans(tmp_path)
    series = plant_series(scans, "plant1", load_growth_bands())
    assert [bool(p.values) for p in series.points] == [True, True, True, False]
    assert "unitless" in series.points[3].note and series.units["height"] == "m"
    assert series.rates_per_day["height"] == pytest.approx(np.log(1.1), abs=0.02)
    assert [a.metric for a in series.alerts] == ["scan"] and "unitless" in series.alerts[0].message
    assert "unitless" in series_csv(series).splitlines()[4]
    overview = build_report(tmp_path, tmp_path / "html").index.read_text()
    assert '<td title="lengths are unitless (no pose priors: an arbitrary scale)' in overview
    unitless = plant_series(scans, "plant2", load_growth_bands())
    assert unitless.rates_per_day["height"] is None and unitless.units["height"] == "unitless"
    assert [p.values["height"] > 0.2 for p in unitless.points] == [True, True]  # each night its own scale


def test_plant_ids_that_are_no_file_names_stay_in_the_report_folder_and_their_pictures_load(tmp_path):
    ids = ["../../escaped", "a/b", "p#1?x", "<script>alert(1)</script>", 'q"\'é☃']
    for k, pid in enumerate(ids):
        for night in range(2):
            pts, cols = tray_and_cylinder(np.random.default_rng(night), (0.0, 0.0, 0.0), 0.04, 0.05 * 1.1 ** night,
                                          n_plant=400, n_tray=500)
            write_recon(tmp_path / "data" / f"s{k}-{night}", pts, cols, pid, f"2026-12-0{night + 1}T22:00:00Z")
    out = tmp_path / "deep" / "er" / "report"
    build_report(tmp_path / "data", out)
    written = sorted(p.relative_to(tmp_path).as_posix() for p in tmp_path.rglob("*growth*"))
    assert written and all(w.startswith("deep/er/report/assets/") and w.count("/") == 4 for w in written), written
    assert len(written) == 2 * len(ids) + 1  # csv and png per plant, and the overview
    pages = [out / "index.html", out / "night-2026-12-01.html", out / "night-2026-12-02.html"]
    html = "".join(p.read_text() for p in pages)
    assert "<script>alert" not in html and "&lt;script&gt;alert(1)&lt;/script&gt;" in html and "q&quot;&#x27;é☃" in html
    sources = re.findall(r'<img src="([^"]*)"', html)
    assert len([s for s in sources if "curve_" in s]) == 2 * len(ids)  # each plant's curve on both nights
    assert all(re.fullmatch(r"assets/[A-Za-z0-9._-]+", s) and (out / s).is_file() for s in sources), sources
    r = CliRunner().invoke(main, ["growth", "a/b", "--data-dir", str(tmp_path / "data"), "--out", str(tmp_path / "g")])
    assert r.exit_code == 0 and sorted(p.name for p in (tmp_path / "g").iterdir())[0].startswith("a_b-"), r.output


def test_a_moved_data_directory_keeps_each_reconstruction_with_its_stack(data_dir, tmp_path):
    first, moved = tmp_path / "on-the-robot", tmp_path / "copied-to-a-laptop"
    shutil.copytree(data_dir, first)
    find_scans(first, reanalyse=True)  # analysis.json names its pictures where they were written
    first.rename(moved)  # and report.json's input.source names the old stacks
    scans = find_scans(moved)
    assert len(scans) == 2 * NIGHTS + 5 and all(s.stack_dir and moved in s.stack_dir.parents for s in scans)
    assert [s.status for s in scans].count("failed") == 2
    page = build_report(moved, tmp_path / "report").nights[dt.date(2026, 12, 1)].read_text()
    assert page.count("_plant_views.png") == 3 and all((tmp_path / "report" / s).is_file()
                                                       for s in re.findall(r'src="([^"]+)"', page))


SHOWN_DAMAGE = {  # analysis.json keys the report shows: each ended the report in a traceback
    "files": ({"files": [1]}, r"files: expected an object or null, got \[1\]"),
    "a file": ({"files": {"plant_views": 5}}, "files.plant_views: expected a path or null, got 5"),
    "scale note": ({"scale_note": 5}, "scale_note: expected a text or null, got 5"),
    "problems": ({"problems": 5}, "problems: expected a list or null, got 5"),
    "a problem": ({"problems": [5]}, r"problems\[0\]: expected a text or null, got 5"),
    "note": ({"plant.metrics.height.note": 5}, "plant.metrics.height.note: expected a text or null, got 5"),
    "metric": ({"plant.metrics.hull_volume": [1]}, r"plant.metrics.hull_volume: expected an object or null, got \[1\]"),
    "colour": ({"plant.metrics.colour": [1]}, r"plant.metrics.colour: expected an object or null, got \[1\]"),
    "mean rgb": ({"plant.metrics.colour.mean_rgb": ["a", "b", "c"]}, r"mean_rgb\[0\]: expected a number or null, got 'a'"),
    "tray plane": ({"plant.tray_plane": "x"}, "plant.tray_plane: expected an object or null, got 'x'"),
    "NaN": ({"plant.metrics.height.value": float("nan")}, "plant.metrics.height.value: expected a finite number"),
    "grass share": ({"grass": {"percent_cut": 5.0, "percent_cut_of_all": "x"}},
                    "grass.percent_cut_of_all: expected a number or null, got 'x'"),
}


@pytest.mark.parametrize("case", SHOWN_DAMAGE)
def test_a_damaged_key_the_report_shows_is_a_failed_scan(tmp_path, case):
    recon = _stack(tmp_path / "data", "plant1", 0, 0.04, 0.05, 10)
    (scan,) = find_scans(tmp_path / "data")
    path = recon / "analysis" / "analysis.json"
    doc = json.loads(path.read_text())
    (dotted, value), = SHOWN_DAMAGE[case][0].items()
    *parents, key = dotted.split(".")
    node = doc
    for name in parents:
        node = node[name]
    node[key] = value
    path.write_text(json.dumps(doc))
    (scan,) = find_scans(tmp_path / "data")
    assert scan.status == "failed" and re.search(SHOWN_DAMAGE[case][1], scan.reason), scan.reason
    result = build_report(tmp_path / "data", tmp_path / "html")
    assert result.num_failed == 1 and "damaged analysis" in result.nights[scan.night].read_text()


def test_a_grass_share_without_the_point_shares_and_a_null_note_are_shown(tmp_path):
    recon = _stack(tmp_path / "data", "plant1", 0, 0.04, 0.05, 10)
    find_scans(tmp_path / "data")
    path = recon / "analysis" / "analysis.json"
    doc = json.loads(path.read_text())
    doc["plant"]["metrics"]["height"]["note"] = None  # a null note ended the page in an AttributeError
    path.write_text(json.dumps({**doc, "grass": {"percent_cut": 41.0, "num_points": 10}}))
    result = build_report(tmp_path / "data", tmp_path / "html")
    assert "<b>41.0 %</b>" in result.nights[dt.date(2026, 11, 30)].read_text() and result.num_failed == 0


def test_growth_names_the_scans_it_leaves_out_for_want_of_a_date(tmp_path):
    """A scan whose manifest has no readable created_utc is in no night: it vanished from the
    series without a word."""
    for k in range(2):
        _stack(tmp_path, "plant1", k, 0.04, 0.05, k)
    bad = _stack(tmp_path, "plant1", 2, 0.04, 0.05, 2).parent
    manifest = json.loads((bad / "manifest.json").read_text())
    (bad / "manifest.json").write_text(json.dumps({**manifest, "created_utc": "last Tuesday"}))
    series = plant_series(find_scans(tmp_path), "plant1", load_growth_bands())
    assert len(series.points) == 2 and [s.stack_dir for s in series.undated] == [bad.resolve()]
    r = CliRunner().invoke(main, ["growth", "plant1", "--data-dir", str(tmp_path), "--out", str(tmp_path / "g")])
    assert r.exit_code == 0 and f"rig: warning: {bad.resolve()}: no readable created_utc ('last Tuesday'), in no night" in r.output
