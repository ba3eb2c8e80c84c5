# The training cell alone (N=3, M=6, P=0.5).
n_robots: [3]
n_objects: [6]
heavy_prob: [0.5]
