"""The generic detection report (``report = "detection"``): rate, FP rate and fps per point."""

from __future__ import annotations

from mirrorbench.bench import plots
from mirrorbench.bench.markdown import METHOD_ROWS, fmt, md_table, rerun_line, setup_lines
from mirrorbench.bench.results import sweep_x_col


def write(info, frames, poses, dets, pts, out):
    x = sweep_x_col(info)
    plots.detection_plots(pts, info, out, x, x, 1.0)
    rows = [[r[x] if x in r else r["point"], METHOD_ROWS.get(r["detector"], r["detector"]), r["views"],
             int(r["n_visible"]), fmt(r["detection_rate"]), f"[{fmt(r['rate_ci_lo'])}, {fmt(r['rate_ci_hi'])}]",
             fmt(r["fp_rate"]), fmt(r["processing_fps"], 1), fmt(r["effective_rate_fps"], 1)]
            for r in pts.to_dict("records")]
    return "\n".join([f"# {info['experiment']['name']}", "", *(setup_lines(info, pts)), "",
                      md_table([x, "detector", "views", "n (visible frames)", "detection rate", "95 % CI", "FP rate",
                                 "processing fps", "effective fps"], rows), "",
                      "![detection rate](detection_rate.png)", "", "![effective rate](effective_rate.png)", "",
                      rerun_line(info), ""])


