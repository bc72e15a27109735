# 7-DOF full-vehicle plant parameters (heave, roll, pitch, 4 unsprung masses).
#
# Values marked "Table 1" are the paper's test vehicle. Everything else is an ASSUMED
# typical value for a mid-size front-engined sedan, chosen inside the ranges of the cited
# references; see docs/plant.md for the derivation (natural frequencies, roll gradient).
# Corner order everywhere: FL, FR, RL, RR. SI units.

geometry:
  curb_mass_kg: 1410.0          # Table 1 (weight)
  wheelbase_m: 2.730            # Table 1
  track_front_m: 1.485          # Table 1
  track_rear_m: 1.495           # Table 1
  # Static front axle share at curb load. Assumed: front-engined FWD sedans carry 58-63 %
  # on the front axle (Gillespie, "Fundamentals of Vehicle Dynamics", SAE 1992, ch. 2;
  # typical-data tables in Heissing & Ersoy, "Chassis Handbook", 2011, ch. 1).
  front_weight_fraction: 0.60
  # Sprung-mass CG height. Assumed: 0.50-0.58 m for sedans (NHTSA inertial parameter
  # measurements, Heydinger et al., SAE 1999-01-1336). Used only to place added load.
  sprung_cg_height_m: 0.55

mass:
  # Unsprung mass per corner (wheel 195/65R15 + tyre ~17-19 kg, hub, brake, knuckle, half of
  # links/driveshaft). Assumed: unsprung ~ 10-12 % of vehicle mass (Gillespie ch. 5);
  # front heavier (driveshaft, larger brakes).
  unsprung_front_kg: 40.0
  unsprung_rear_kg: 35.0
  # Sprung-mass inertias about the sprung CG at curb load. Assumed: NHTSA measurements of
  # mid-size sedans (SAE 1999-01-1336) give whole-vehicle Ixx ~ 450-650, Iyy ~ 2000-3000 kg m2;
  # sprung-only values are lower. Pitch: dynamic index Iyy / (m_s a b) ~ 0.8-1.0 (Gillespie ch. 5).
  roll_inertia_kgm2: 520.0
  pitch_inertia_kgm2: 1850.0

load:
  # The plant's total mass ranges from curb 1410 kg to 2000 kg fully loaded (paper 3.2).
  max_total_mass_kg: 2000.0
  # Extra load (passengers + luggage) is added to the sprung mass as one lumped mass at this
  # point. Assumed: the centroid of 5 occupants (front H-points ~1.1 m, rear ~2.0 m behind the
  # front axle) plus luggage in the boot (~3.1 m) lies ~1.75 m behind the front axle, on the
  # centre line, ~0.50 m above ground.
  x_behind_front_axle_m: 1.75
  y_left_m: 0.0
  z_m: 0.50
  # The load is spread over the cabin: own radii of gyration (assumed, cabin half-width / half
  # length of the occupied area).
  radius_of_gyration_x_m: 0.40
  radius_of_gyration_y_m: 0.70

suspension:
  front:
    # Wheel rate (spring rate referred to the wheel). Chosen so that the curb ride frequency
    # (spring in series with tyre) is ~1.2 Hz front / ~1.35 Hz rear, the usual flat-ride
    # tuning of sedans, 1.0-1.5 Hz (Gillespie ch. 6; Milliken & Milliken, "Race Car Vehicle
    # Dynamics", SAE 1995, ch. 16).
    wheel_rate_npm: 24000.0
    # Anti-roll bar, as roll stiffness at the wheels (N m/rad). Assumed: gives a roll gradient
    # of ~5 deg/g, typical 4-7 deg/g for sedans (Gillespie ch. 8; Milliken ch. 16).
    arb_roll_stiffness_nmprad: 18000.0
    # Installation (motion) ratio damper stroke / wheel travel. Assumed 0.65: double wishbone
    # dampers on the lower arm give 0.55-0.7 (Milliken & Milliken ch. 16-17; Dixon,
    # "Suspension Geometry and Computation", Wiley 2009, ch. 5).
    installation_ratio: 0.65
  rear:
    wheel_rate_npm: 19500.0
    arb_roll_stiffness_nmprad: 4000.0
    installation_ratio: 0.65

tyre:
  # 195/65R15 91H at ~2.2 bar: radial stiffness ~180-230 kN/m (Pacejka, "Tire and Vehicle
  # Dynamics", 3rd ed. 2012, ch. 9; Gillespie ch. 5 gives passenger tyres ~1000-1300 lb/in).
  # Assumed 200 kN/m, linear, point contact, lifts off when the contact force reaches zero.
  radial_stiffness_npm: 200000.0
  # Tyre radial damping is small: ~50-300 N s/m (Pacejka ch. 9). Assumed.
  radial_damping_nspm: 150.0

damper:
  # Dry (Coulomb) friction per damper, at the piston: 50-100 N for passenger cars (paper 3.2).
  # Assumed mid value; the plant can be built with any value per damper.
  friction_n: 75.0
  # Smooth Coulomb: F = F_c tanh(v / v_eps). Assumed 8 mm/s (stick band of seals/bushes).
  friction_v_eps_mps: 0.008
  # Force factor minus one per damper (FL, FR, RL, RR): new dampers deviate ~ +-10 %, worn
  # ones lose more (paper 3.2). Nominal plant: no deviation.
  deviation: [0.0, 0.0, 0.0, 0.0]
  # First-order valve lag T between the stepper position and the effective valve position.
  # ASSUMED 10 ms (the paper's Eq. 2a has a lag T but gives no value).
  valve_lag_s: 0.010

bump_stop:
  # Jounce bumper and rebound stop, both acting at the damper (force at the piston, mapped to
  # the wheel by the installation ratio like the damper force). Clearances are damper stroke
  # from CURB ride height (the stroke sensor's zero), so a loaded car sits nearer the bumper:
  # at 2000 kg the rear static stroke is -62 mm, leaving 23 mm. ASSUMED values for a mid-size
  # sedan: wheel travel from design load to bumper contact ~70-90 mm, total wheel travel
  # ~180-200 mm (Reimpell, Stoll & Betzler, "The Automotive Chassis", 2nd ed. 2001, ch. 5;
  # Heissing & Ersoy, "Chassis Handbook", 2011, ch. 3, auxiliary springs); here 85 mm at the
  # damper = 131 mm at the wheel from curb, ~90 mm at the rear wheel from a design load of
  # ~1650 kg.
  jounce_clearance_m: 0.085
  # Microcellular polyurethane (MCU) jounce bumper: soft at first contact, steeply progressive
  # towards block (Heissing & Ersoy ch. 3; BASF Cellasto jounce-bumper data). Modelled as
  # F = k1 e + k3 e^3 of the penetration e: 1.3 kN at 15 mm, 2.2 kN at 20 mm, 11.6 kN at
  # 40 mm. ASSUMED, inside the range of MCU bumpers of this car class. Purely elastic (the
  # elastomer's hysteresis is small next to the damper's force and is not modelled).
  jounce_k1_npm: 50000.0
  jounce_k3_npm3: 150000000.0
  # Rebound (top-out) stop inside the damper: shorter and stiffer. ASSUMED 60 mm extension at the
  # damper (92 mm at the wheel) from curb; 2x the bumper's rates (Reimpell ch. 5: rebound
  # stops are elastomer or spring rings in the damper tube).
  rebound_clearance_m: 0.060
  rebound_k1_npm: 100000.0
  rebound_k3_npm3: 300000000.0

stepper:
  step_time_s: 0.0075           # paper 2: 7.5 ms per step, nine steps 0..8
  timeout_s: 0.050              # assumed: fail-safe after 50 ms without a valid command
  failsafe_step: 4              # assumed: medium (level C) fail-safe damping

sensors:
  accel:
    # MEMS accelerometer, noise density ~150-250 ug/sqrt(Hz) over ~250 Hz bandwidth gives
    # ~0.02-0.04 m/s2 RMS (e.g. ADXL-class data sheets). Assumed.
    noise_sigma_mps2: 0.02
    # Residual offset after calibration, per sensor (assumed, ~5 mg).
    bias_sigma_mps2: 0.05
    # 16-bit ADC over +-8 g: 0.0024 m/s2 (below the bus scale 0.03 m/s2).
    quantum_mps2: 0.0025
  stroke:
    noise_sigma_m: 0.00005      # 0.05 mm RMS, potentiometric/Hall stroke sensor (assumed)
    bias_sigma_m: 0.0002        # 0.2 mm mounting/calibration offset (assumed)
    quantum_m: 0.000025         # 0.025 mm (below the bus scale 0.032 mm)

limitz:
  # Physical rate limits for the daemon's plausibility check: a sensor value that changed
  # faster than this since the corner's last good one is rejected (a frame that passed CRC and
  # counter by chance cannot inject a step). Measured in affosmc sim (truth, 20 s, passive-hard
  # and AFFOSMC, roads D, E, bump, pothole at 10/20/60 km/h): at most 3.0 m/s2 and 5.8 mm per
  # 2 ms sample (1500 m/s3, 2.9 m/s). The limits leave a factor of 1.7 on top for harsher events.
  # With the bump stops, a loaded car on road E strikes its jounce bumpers: measured (truth, 20 s,
  # passive soft/hard and AFFOSMC, 2,000 kg) 2,530 m/s3 at 60 km/h and 3,330 m/s3 / 3.3 m/s at
  # 80 km/h, so the jerk limit is 6,000 m/s3 (x1.8); the stroke rate limit keeps x1.5.
  body_jerk_max_mps3: 6000.0    # body vertical jerk above a damper
  stroke_rate_max_mps: 5.0      # damper piston speed
