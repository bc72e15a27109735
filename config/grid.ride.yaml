# The ride grid of issue 10 as run for docs/ride-grid.md, random roads (the events have their own
# file, grid.ride-events.yaml): the default law, the ride-policy laws and the clipped-optimal law,
# and the two bounds (the three passive settings run as references), roads B-E, five speeds, the
# four plants and the eight evaluation seeds of grid.full.yaml; 60 s a run as grid.full.yaml
# (58 s measured after the 2 s settling), 5,760 runs, ~15 min on one worker:
#   affosmc sweep config/grid.ride.yaml --out sweep-runs/ride
#   affosmc sweep config/grid.ride-events.yaml --out sweep-runs/ride-events
#   python benchmarks/evaluate_grid.py --from-sweep sweep-runs/ride sweep-runs/ride-events --out grid-runs/ride
#   python benchmarks/check_grid.py grid-runs/ride/summary.json
duration_s: 60.0
settle_s: 2.0
roads: [B, C, D, E]
speeds_kmh: [10, 20, 40, 60, 80]
plants:
  nominal: {}
  paper: {load_kg: 1800.0, damper_deviation: -0.10, friction_n: 75.0}
  loaded-weak: {load_kg: 2000.0, damper_deviation: -0.10, friction_n: 100.0}
  light-strong: {load_kg: 1410.0, damper_deviation: 0.10, friction_n: 50.0}
seeds: [1, 2, 3, 4, 5, 6, 7, 8]
tuning_seeds: [101, 102, 103, 104, 105, 106, 107, 108]
laws: [skyhook-adaptive, clipped-optimal, osmc-adaptive, affosmc-adaptive, active-skyhook, ideal-semi-active]
