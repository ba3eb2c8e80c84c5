# [ours] Grid C, large teams: N ∈ {12, 24}, M ∈ {20, 40}, P = 0.5, beyond the study's grids; the
# learned actors run as trained at (3, 6). Not in mtorch-eval's default grids (every method and
# the published actors take about 16 min on one core); add it with
#   mtorch-eval +grid@grids.C=c
# or time each row (wall_s, the grid_c_scale table) with benchmarks/grid_c.py.
n_robots: [12, 24]
n_objects: [20, 40]
heavy_prob: [0.5]
