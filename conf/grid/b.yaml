# Grid B, versatility (SPEC §4).
n_robots: [6]
n_objects: [10]
heavy_prob: [0.0, 0.25, 0.5, 0.75, 1.0]
