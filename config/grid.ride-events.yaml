# The ride grid of issue 10, the bump and pothole events (8 s a run: the event comes 1 s after
# the 2 s settling time, front then rear axle, and rings down by then). Random roads:
# grid.ride.yaml, which says how to run and summarise both.
#   affosmc sweep config/grid.ride.yaml --out sweep-runs/ride
#   affosmc sweep config/grid.ride-events.yaml --out sweep-runs/ride-events
#   python benchmarks/evaluate_grid.py --from-sweep sweep-runs/ride sweep-runs/ride-events --out grid-runs/ride
#   python benchmarks/check_grid.py grid-runs/ride/summary.json
duration_s: 8.0
settle_s: 2.0
roads: [bump, pothole]
speeds_kmh: [10, 20, 40, 60, 80]
plants:
  nominal: {}
  paper: {load_kg: 1800.0, damper_deviation: -0.10, friction_n: 75.0}
  loaded-weak: {load_kg: 2000.0, damper_deviation: -0.10, friction_n: 100.0}
  light-strong: {load_kg: 1410.0, damper_deviation: 0.10, friction_n: 50.0}
seeds: [1, 2, 3, 4, 5, 6, 7, 8]
tuning_seeds: [101, 102, 103, 104, 105, 106, 107, 108]
laws: [skyhook-adaptive, clipped-optimal, osmc-adaptive, affosmc-adaptive, active-skyhook, ideal-semi-active]
