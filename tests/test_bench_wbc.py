"""`wlm bench wbc`: the split of a control step has its fields and adds up."""

import math

from wlm.wbc.benchmark import STAGES, run


def test_bench_wbc_reports_every_stage_per_preset():
    out = run(("default", "placo"), steps=20, worlds=3)
    assert set(out) == {"default", "placo"}
    for r in out.values():
        assert r["steps"] == 20
        assert set(r["stages_median_ms"]) == {s for s, _, _ in STAGES}
        assert all(v > 0 and math.isfinite(v) for v in r["stages_median_ms"].values())
        assert 0 < r["proxsuite_wholebody_solve_median_ms"] < r["stages_median_ms"]["wholebody_qp"]
        assert sum(r["stages_median_ms"].values()) < 3 * r["total_median_ms"]
        assert r["worlds"] == 3 and r["single_world_median_ms"] > 0
