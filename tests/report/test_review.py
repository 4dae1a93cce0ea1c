"""`chua-mission review`: the page and every figure from real demo logs (a complete flight and
a degraded one: a failed vehicle and the abort it causes), a crash-cut log, bad input, and
the page opened in real headless Chromium."""

from __future__ import annotations

import asyncio
import base64
import json
import re
import shutil
import struct
from dataclasses import replace
from pathlib import Path

import chromium
import numpy as np
import pytest

from chua_mission.cli import main
from chua_mission.demo import run_demo
from chua_mission.emulator.config import FaultConfig
from chua_mission.mission import load_mission
from chua_mission.report import review as R
from chua_mission.report.flightlog import LogError, read_log
from chua_mission.report.page import write_review
from chua_mission.report.review import geometry

SMALL = Path(__file__).resolve().parents[1] / "flight" / "small.toml"
PNG_MAGIC = b"\x89PNG\r\n\x1a\n"
ALL = [stem for stem, _, _ in R.FIGURES]
# every test reads the logs of demo flights (the fixtures fly them) or opens Chromium: slow
pytestmark = pytest.mark.slow


def _fly(log_dir: Path, **kw) -> Path:
    asyncio.run(run_demo(load_mission(SMALL), trial=2, log_dir=log_dir, mission_path=SMALL,
                         **kw))
    return log_dir


@pytest.fixture(scope="module")
def demo_log(tmp_path_factory) -> Path:
    """A complete 10 s demo flight of the small mission, with its ideal run."""
    return _fly(tmp_path_factory.mktemp("review") / "demo", T=10.0)


@pytest.fixture(scope="module")
def degraded_log(tmp_path_factory) -> Path:
    """F2.2's link goes silent at 4 s: it is marked failed and the swarm aborts (hold-all);
    L2 hears no rate from 1.0 to 2.5 s of mission time (stale after rate_timeout_s, 0.5 s:
    its feedforward off)."""
    def configure(cfgs):
        out = list(cfgs)
        out[5] = replace(out[5], faults=FaultConfig(outage=(4.0, 1000.0)))  # F2.2
        return out

    return _fly(tmp_path_factory.mktemp("review") / "degraded", T=10.0, configure=configure,
                ideal=False, rate_loss=lambda lid, t: lid == "L2" and 1.0 <= t < 2.5)


def png_size(data: bytes) -> tuple[int, int]:
    assert data[:8] == PNG_MAGIC
    return struct.unpack(">II", data[16:24])


def embedded(html: str) -> dict[str, bytes]:
    return {m.group(1): base64.b64decode(m.group(2)) for m in re.finditer(
        r'<img id="fig-(\w+)"[^>]*src="data:image/png;base64,([A-Za-z0-9+/=]+)"', html)}


def by_gid(fig, gid: str):
    found = [a for a in fig.findobj() if a.get_gid() == gid]
    assert found, f"no artist {gid}"
    return found


# ---------------------------------------------------------------------------- the page


@pytest.fixture(scope="module")
def demo_page(demo_log, tmp_path_factory) -> tuple[Path, str]:
    """`chua-mission review LOGDIR` on a copy of the demo log: (the copy, what it printed)."""
    import contextlib
    import io

    log = tmp_path_factory.mktemp("page") / "copy"
    shutil.copytree(demo_log, log)
    out = io.StringIO()
    with contextlib.redirect_stdout(out):
        assert main(["review", str(log)]) == 0
    return log, out.getvalue()


def test_the_page_of_a_demo_log_embeds_every_figure_and_writes_them_beside_it(demo_page):
    log, printed = demo_page
    page = log / "review.html"  # the default: in the log directory
    assert f"{page}" in printed and "(complete)" in printed
    html = page.read_text()
    imgs = embedded(html)
    assert sorted(imgs) == sorted(ALL)
    for stem, data in imgs.items():
        beside = log / f"review-{stem}.png"
        assert beside.read_bytes() == data  # the PNG beside the page is the one embedded
        w, h = png_size(data)
        assert 600 <= w <= 1100 and 300 <= h <= 1400, (stem, w, h)
    assert "http" not in html  # nothing from outside: it opens offline
    assert "<script" not in html
    summary = json.loads((log / "summary.json").read_text())
    assert '<b class="complete">complete</b>' in html
    # the headline's metrics beside the ideal run's
    ideal = np.load(log / "ideal.npz")
    ideal_m = json.loads(str(ideal["metrics"]))
    row = re.search(r"<td>T_g</td><td>([^<]+)</td><td>([^<]+)</td>", html)
    assert row, "no T_g row with flight and ideal"
    assert row.group(1) == f"{summary['metrics']['T_g']:.4g} s"
    assert row.group(2) == f"{ideal_m['T_g']:.4g} s"
    assert "Not drawn" not in html


def test_the_figures_draw_the_logged_numbers(demo_log):
    rec = read_log(demo_log)
    m = rec.mission
    ref = R.reference_figure(rec)
    lo, hi = m.windows["arrival"]
    span = by_gid(ref, "window-arrival")[0].get_path().vertices
    span = by_gid(ref, "window-arrival")[0].get_patch_transform().transform(span)
    assert span[:, 0].min() == pytest.approx(lo)
    assert span[:, 0].max() == pytest.approx(hi)
    t_g = rec.summary["metrics"]["T_g"]
    assert by_gid(ref, "T_g")[0].get_xdata()[0] == pytest.approx(t_g)
    assert by_gid(ref, "band-hi")[0].get_ydata()[0] == pytest.approx(m.band[1])
    sent = by_gid(ref, "rate-sent")[0]
    # every CHUA_RATE leader 1 sent, as it travelled (float32)
    assert len(sent.get_xdata()) == rec.tracks["L1"].t.size
    np.testing.assert_allclose(sent.get_ydata(), rec.tracks["L1"].rate, atol=1e-6)
    # s(t) from leader 1's position and error reaches D at the logged arrival
    t, s, how = geometry.reference_progress(rec)
    assert "formation error" in how
    assert np.interp(t_g, t, s) == pytest.approx(m.D, abs=0.1)
    np.testing.assert_allclose(s, np.interp(t, rec.ideal["t"], rec.ideal["s"]), atol=0.05)
    form = R.formation_figure(rec)
    bound = [e["bound_m"] for e in rec.events if e["event"] == "divergence-bound"]
    assert len(bound) == 1
    assert by_gid(form, "divergence-bound")[0].get_ydata()[0] == pytest.approx(bound[0])
    err = by_gid(form, "error-F1.1")[0]
    np.testing.assert_allclose(err.get_ydata(), rec.tracks["F1.1"].error)
    # the shape error is zero for a swarm exactly on its stations, and the max over pairs
    # of the flight is what the distances say
    tt, mx, _ = geometry.shape_error(rec)
    P = {a: np.array([tr.x[-1], tr.y[-1]]) for a, tr in rec.tracks.items()}
    C = geometry.station_offsets(rec)
    ids = list(P)
    want = max(abs(np.linalg.norm(P[a] - P[b]) - np.linalg.norm(C[a] - C[b]))
               for i, a in enumerate(ids) for b in ids[i + 1:])
    assert mx[-1] == pytest.approx(want)
    tracks = R.tracks_figure(rec)
    assert by_gid(tracks, "R_A")[0].get_radius() == pytest.approx(m.R_A)
    goal = by_gid(tracks, "goal")[0]
    np.testing.assert_allclose([goal.get_xdata()[0], goal.get_ydata()[0]],
                               rec.summary["endpoints_read_back"][1])
    assert len(by_gid(tracks, "snapshot")) == 4
    assert by_gid(tracks, "ideal-track")
    names = [n for n, _, _ in R.phases(rec)]
    assert names[:2] == ["connect", "upload"] and "transit" in names and names[-1] == "hold"
    # link health: every telemetry message each vehicle sent is in its row of the heat map
    w0 = min(float(lk.t.min()) for lk in rec.links.values())
    t, links, grid = R.link_rates(rec, R.TELEMETRY_IDS, True, w0)
    width = t[1] - t[0]
    for k, name in enumerate(links):
        lk = rec.links[name]
        sent = int(np.sum(np.isin(lk.msgid, R.TELEMETRY_IDS) & (lk.sysid == lk.system_id)))
        assert sent > 100 and grid[k].sum() * width == pytest.approx(sent), name


def test_a_degraded_flight_names_the_failed_vehicle_and_marks_the_abort(degraded_log,
                                                                        tmp_path):
    r = write_review(degraded_log, tmp_path / "d.html")
    assert r.status == "degraded"
    assert sorted(r.figures) == sorted(s for s in ALL if s != "ideal")
    assert "ideal" in r.skipped
    html = r.html.read_text()
    assert '<b class="degraded">degraded</b>' in html
    assert "F2.2 (system 6) failed: telemetry stale" in html
    assert "transit aborted" in html
    assert sorted(embedded(html)) == sorted(r.figures)
    rec = read_log(degraded_log)
    form = R.formation_figure(rec)
    abort = [e["t"] for e in rec.events if e["event"] == "abort"]
    assert by_gid(form, "event-abort")[0].get_xdata()[0] == pytest.approx(abort[0])
    assert by_gid(form, "event-vehicle-failed")
    assert by_gid(R.tracks_figure(rec), "failed-F2.2")
    timeline = R.timeline_figure(rec)
    assert by_gid(timeline, "event-vehicle-failed") and by_gid(timeline, "event-abort")
    assert [n for n, _, _ in R.phases(rec)][-1] == "hold"
    # L2's stale rate: shaded on the rate panel, its share of periods in the agent table
    stale = rec.tracks["L2"].flagged("rate-stale")
    assert 0.05 <= stale.mean() and rec.tracks["L2"].t[stale].min() >= 1.45
    assert R.describe(rec)["L2"]["stale_rate"] == pytest.approx(stale.mean())
    assert R.describe(rec)["L1"]["stale_rate"] == 0.0
    labels = [t.get_text() for t in R.reference_figure(rec).axes[1].get_legend().get_texts()]
    assert "L2 rate stale" in labels
    assert f"{100 * stale.mean():.1f} %" in html
    # F2.2's link went silent: its telemetry gap is the largest, and longer than the others'
    gaps = R.link_gaps(rec)
    assert max(gaps, key=gaps.get) == "F2.2-sys6"


def test_a_distributed_log_takes_the_commands_and_rates_from_the_agents_logs(demo_log,
                                                                            tmp_path):
    """The ground station's rows of a distributed flight have no commands or applied rates
    (nan); each agent's own log under agents/<id>/ has them, row for row in mission time."""
    log = tmp_path / "dist"
    shutil.copytree(demo_log, log)
    lines = (log / "trajectory.csv").read_text().splitlines()
    head, rows = lines[0], [r.split(",") for r in lines[1:]]
    for aid in ("L2", "F1.1"):
        mine = [r for r in rows if r[1] == aid]
        (log / "agents" / aid).mkdir(parents=True)
        (log / "agents" / aid / "trajectory.csv").write_text(
            "\n".join([head] + [",".join(r[:11] + ["nan", "nan"] + r[13:]) for r in mine])
            + "\n")
        (log / "agents" / aid / "summary.json").write_text(
            json.dumps({"agent": aid, "complete": True}))
    for r in rows:
        if r[1] in ("L2", "F1.1"):
            r[9] = r[10] = "nan"
            r[13] = "nan" if r[1] == "L2" else ""
    (log / "trajectory.csv").write_text("\n".join([head] + [",".join(r) for r in rows])
                                        + "\n")
    want, got = read_log(demo_log), read_log(log)
    assert sorted(got.agents) == ["F1.1", "L2"]
    for aid in ("L2", "F1.1"):
        for col in ("sp_x", "sp_y", "rate", "ex"):
            np.testing.assert_array_equal(getattr(got.tracks[aid], col),
                                          getattr(want.tracks[aid], col))


# ---------------------------------------------------------------------------- partial logs


def test_a_log_cut_off_by_a_crash_still_renders_what_exists(demo_log, tmp_path, capsys):
    log = tmp_path / "cut"
    shutil.copytree(demo_log, log)
    (log / "summary.json").unlink()
    (log / "ideal.npz").unlink()
    traj = (log / "trajectory.csv").read_text()
    (log / "trajectory.csv").write_text(traj[: len(traj) // 2 + 7])  # mid-row
    ev = (log / "events.jsonl").read_text().splitlines()
    (log / "events.jsonl").write_text("\n".join(ev[:-2]) + "\n" + ev[-2][:20])
    tl = log / "links" / "F1.1-sys3.tlog"
    tl.write_bytes(tl.read_bytes()[:-5])
    assert main(["review", str(log), "--out", str(tmp_path / "cut.html")]) == 0
    assert "(incomplete)" in capsys.readouterr().out
    html = (tmp_path / "cut.html").read_text()
    for note in ("summary.json: missing", "trajectory.csv: last row cut short",
                 "events.jsonl: last line cut short", "links/F1.1-sys3.tlog: ends inside a "
                 "packet"):
        assert note in html, note
    assert {"tracks", "formation", "reference", "velocity", "timeline"} <= set(embedded(html))


def test_a_log_with_only_events_draws_its_timeline(demo_log, tmp_path):
    log = tmp_path / "early"
    log.mkdir()
    shutil.copy(demo_log / "events.jsonl", log)
    r = write_review(log)
    assert list(r.figures) == ["timeline"] and r.status == "incomplete"


# ---------------------------------------------------------------------------- bad input


@pytest.mark.parametrize("damage, message", [
    (lambda d: (d / "summary.json").write_text("{not json"), r"summary\.json: not JSON"),
    (lambda d: (d / "trajectory.csv").write_text("a,b,c\n1,2,3\n"),
     r"trajectory\.csv, line 1: header 'a,b,c'"),
    (lambda d: (d / "trajectory.csv").write_text(
        (d / "trajectory.csv").read_text().replace(",L2,", ",L2,", 1).split("\n", 3)[0] + "\n"
        + "0.0,L1,1,1,2,oops,0,0,velocity,0,0,0,0,1,\n0.0,L2,2,1,2,3,0,0,velocity,0,0,0,0,1,\n"),
     r"trajectory\.csv, line 2: z = 'oops': not a number"),
    (lambda d: (d / "events.jsonl").write_text("garbage\n{\"event\": \"hold\"}\n"),
     r"events\.jsonl, line 1: not a JSON object"),
    (lambda d: (d / "links" / "L1-sys1.tlog").write_bytes(b"\0" * 8 + b"\x42" * 40),
     r"L1-sys1\.tlog: byte 8 = 0x42: not a MAVLink start byte"),
    (lambda d: (d / "mission.toml").write_text("[swarm]\nclusters = 0\n"),
     r"mission\.toml: not a valid mission"),
])
def test_a_corrupt_file_is_named_and_exits_2(demo_log, tmp_path, capsys, damage, message):
    log = tmp_path / "bad"
    shutil.copytree(demo_log, log)
    damage(log)
    assert main(["review", str(log)]) == 2
    err = capsys.readouterr().err
    assert re.search(message, err), err
    assert str(log) in err
    assert not (log / "review.html").exists()


def test_not_a_log_directory_exits_2_naming_it(tmp_path, capsys):
    empty = tmp_path / "empty"
    empty.mkdir()
    assert main(["review", str(empty)]) == 2
    assert f"{empty}: not a flight log directory" in capsys.readouterr().err
    f = tmp_path / "summary.json"
    f.write_text("{}")
    assert main(["review", str(f)]) == 2
    assert "is not a directory" in capsys.readouterr().err
    assert main(["review", str(tmp_path / "nope")]) == 2
    assert "does not exist" in capsys.readouterr().err
    with pytest.raises(LogError):
        read_log(empty)


def test_out_must_be_a_file(demo_log, tmp_path, capsys):
    assert main(["review", str(demo_log), "--out", str(tmp_path)]) == 2
    assert "--out" in capsys.readouterr().err


# ---------------------------------------------------------------------------- the browser

def _need_chromium() -> None:
    if chromium.find_chromium() is None:
        pytest.skip("no chromium on PATH: install Debian's package (apt-get install -y "
                    "chromium; .ci/run does) to open the review page in a real browser")


def test_the_page_renders_in_headless_chromium_with_its_images_and_no_errors(demo_page):
    _need_chromium()
    log, _ = demo_page
    out = chromium.render(log / "review.html", screenshot=True)
    assert out.title == "Flight review: copy"
    assert out.errors == [], out.errors
    assert sorted(i["id"] for i in out.images) == sorted(f"fig-{s}" for s in ALL)
    for img in out.images:  # decoded by the browser at the size the PNG has
        want = png_size((log / f"review-{img['id'][4:]}.png").read_bytes())
        assert img["complete"] and (img["naturalWidth"], img["naturalHeight"]) == want, img
    assert png_size(out.screenshot) == (1000, 1400)


def test_the_browser_check_catches_a_broken_image_and_a_console_error(tmp_path):
    _need_chromium()
    page = tmp_path / "broken.html"
    page.write_text('<!DOCTYPE html><html><head><meta charset="utf-8"><title>x</title></head>'
                    '<body><img id="bad" src="data:image/png;base64,iVBORw0KGgoAAAA=">'
                    "<script>console.error('boom')</script></body></html>")
    out = chromium.render(page)
    assert out.images == [{"id": "bad", "complete": True, "naturalWidth": 0,
                           "naturalHeight": 0}]
    assert any("boom" in e for e in out.errors), out.errors
