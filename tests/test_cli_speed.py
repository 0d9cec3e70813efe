"""`pic speed` runs end to end and reports consistent rates (a smoke test: no timing is asserted)."""
import json

from app.cli import main
from tracer.integrator import LOOPS, MEGAKERNEL_STAGES, STAGES
from cli_checks import one_line_error


def test_speed_reports_every_estimator_with_its_ceiling(tmp_path, capsys):
    out = tmp_path / "speed.json"
    assert main(["speed", "--scenes", "cornell-glossy", "--res", "24x24", "--spp", "2", "--repeats", "1",
                 "--json", str(out)]) == 0
    table = capsys.readouterr().out
    doc = json.loads(out.read_text())
    assert doc["written_by"] == "pic speed"
    rows = doc["rows"]
    # One row per estimator and loop of the integrator.
    assert [(r["estimator"], r["loop"]) for r in rows] == [(e, loop) for e in ["D", "ID", "IG", "IS", "full"]
                                                           for loop in LOOPS]
    for r in rows:
        assert r["estimator"] in table
        assert r["paths_per_s"] > 0 and r["rays_per_s"] > 0 and r["raw_rays_per_s"] > 0
        assert r["raw_batched_rays_per_s"] > 0
        assert r["ratio"] == r["rays_per_s"] / r["raw_rays_per_s"]
        # A path has a camera ray; the full tracer also traces shadow rays and bounces.
        assert r["rays_per_path"] >= 1.0
        # Stage shares of the timed wall time: every stage of the loop, none negative, summing to 1.
        share = r["stage_share"]
        stages = STAGES if r["loop"] == "wavefront" else MEGAKERNEL_STAGES
        assert set(share) == set(stages) | {"other"} and min(share.values()) >= 0.0
        assert abs(sum(share.values()) - 1.0) < 1e-9
        if r["loop"] == "wavefront":
            assert share["intersect"] > 0 and share["shade"] > 0
        else:
            assert share["paths"] > 0
    # Each loop's share table is printed, the megakernel's included (one line per estimator).
    assert "share of wavefront wall time" in table and "share of megakernel wall time" in table
    mega = table.split("share of megakernel wall time")[1].splitlines()
    assert sum(line.startswith("cornell-glossy") for line in mega) == 5
    # Both loops trace the very same paths.
    for a, b in zip(rows[::2], rows[1::2]):
        assert a["rays_per_path"] == b["rays_per_path"]
    assert rows[-1]["rays_per_path"] > rows[0]["rays_per_path"] > 1.0


def test_speed_bad_arguments_are_one_line_errors(capsys):
    assert main(["speed", "--scenes", "cornell", "--res", "16x16", "--estimators", "D,XX"]) == 2
    assert "XX" in one_line_error(capsys)
    assert main(["speed", "--scenes", "cornell", "--res", "16x16", "--spp", "0"]) == 2
    assert main(["speed", "--scenes", "nosuch", "--res", "16x16"]) == 2


def test_speed_estimators_the_scene_lacks_are_refused(capsys):
    assert main(["speed", "--scenes", "cornell", "--res", "16x16", "--estimators", "IG"]) == 2
    err = capsys.readouterr()
    assert "cornell has none of them" in err.err and err.out == ""


def test_share_tables_only_for_the_loops_that_ran():
    """Without the native Embree library only the wavefront loop runs: no empty megakernel table."""
    from app.measure.speed import SpeedRow, format_rows

    share = dict.fromkeys(STAGES, 0.1)
    share["other"] = 1.0 - sum(share.values())
    row = SpeedRow("cornell", (8, 8), "full", "wavefront", 1, 1.0, 2.0, 4.0, 0.5, 2.0, share, 3.0)
    table = format_rows([row])
    assert "share of wavefront wall time" in table and "share of megakernel wall time" not in table
