# [ours] Grid C, large teams: N ∈ {12, 24}, M ∈ {20, 40}, P = 0.5, beyond the study's grids.
# Not in mtorch-eval's default grids (it costs several times A and B together); select it with
#   mtorch-eval grid@grids.C=c
n_robots: [12, 24]
n_objects: [20, 40]
heavy_prob: [0.5]
