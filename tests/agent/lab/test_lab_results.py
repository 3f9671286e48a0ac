from agent.lab.results import make_row, read_table, write_table


def test_the_table_round_trips_numbers_lists_text_and_missing_values(tmp_path):
    rows = [
        make_row(
            run_id="0123456789012345",
            status="ok",
            error=None,
            method="ipp/quadtree",
            field="000_gt",
            axes={"planner.kind": "ipp", "vehicle.start_m": [1.5, 2.0]},
            start_m=(1.5, 2.0),
            figures={"t80_s": 12.5, "steps": 7, "stop_reason": "budget"},
            wall_s=3.25,
            host="vm",
        ),
        make_row(
            run_id="1e10000000000000",
            status="failed",
            error="boom, badly",
            method="lawnmower",
            field="000_gt",
            axes={"planner.kind": "lawnmower"},
            start_m=None,
            figures=None,
            wall_s=None,
            host=None,
        ),
    ]
    write_table(tmp_path / "results.csv", rows)
    back = read_table(tmp_path / "results.csv")
    assert back[0]["run_id"] == "0123456789012345" and back[1]["run_id"] == "1e10000000000000"
    assert back[0]["vehicle.start_m"] == [1.5, 2.0] and back[0]["t80_s"] == 12.5 and back[0]["steps"] == 7
    assert back[1]["t80_s"] is None and back[1]["error"] == "boom, badly" and back[1]["start_x_m"] is None
    assert list(back[0])[:7] == ["run_id", "status", "error", "method", "field", "start_x_m", "start_y_m"]
