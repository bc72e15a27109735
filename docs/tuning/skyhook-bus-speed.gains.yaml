# law: skyhook-adaptive (on top of its tuned gains). The road-holding guard on the vehicle speed from
# the bus: trial 101 of the skyhook-bus-speed study (tuning seeds 101-108), docs/tuning/road-holding-guard.md.
# Seeds 1-8: misses 4 against the default's 8, mean a_v 0.9938 against 0.9937; not the default.
bus_speed: 1.0
guard_step: 7.704
guard_class: 0.3756
guard_class_span: 0.4347
guard_speed_mps: 18.2
guard_speed_span_mps: 9.062
guard_exc_mps2: 0.4154
guard_span_mps2: 2.177
guard_sag_m: 0.03212
