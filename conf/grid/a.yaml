# Grid A, scalability (SPEC §4).
n_robots: [3, 6]
n_objects: [4, 6, 8, 10]
heavy_prob: [0.5]
