# Frozen copy for the golden tests: do not edit (the golden programs depend on it).


name: golden-gcode
description: Simulated two-nozzle pneumatic DIW printer (G-code), for dry runs and tests
dialect:
  name: gcode
  start: ["G21", "G90", "M83", "G28"]
  end: ["M84"]
  pause: "M0 {message}"
  decimals: 4
motion:
  x: {min_mm: 0.0, max_mm: 200.0, max_speed_mm_s: 100.0, max_accel_mm_s2: 1000.0}
  y: {min_mm: 0.0, max_mm: 200.0, max_speed_mm_s: 100.0, max_accel_mm_s2: 1000.0}
  z: {min_mm: 0.0, max_mm: 100.0, max_speed_mm_s: 10.0, max_accel_mm_s2: 200.0}
  max_accel_mm_s2: 1000.0
  junction: deviation
  junction_deviation_mm: 0.013
  command_overhead_s: 0.0
process:
  filament_width_mm: 0.48
  layer_height_mm: 0.3
  lift_height_mm: 1.0
  print_speed_mm_s: 5.0
  travel_speed_mm_s: 20.0
  z_speed_mm_s: 5.0
  start_dwell_s: 0.2
  stop_dwell_s: 0.1
  lead_in_mm: 0.0
  lead_out_mm: 0.0
  clearance_mm: 0.2
  safe_z_mm: 10.0
  tool_change_s: 2.0
  ink_swap_s: 120.0
  prime_length_mm: 5.0
  plate_origin_mm: [20.0, 20.0]
  beam_spacing_mm: 5.0
  park_mm: [0.0, 0.0, 30.0]
  max_layers: 8
tools:
  - name: T0
    ink: magnetic
    offset_mm: [0.0, 0.0, 0.0]
    valve: {kind: mcode, on_command: "M42 P4 S255", off_command: "M42 P4 S0", switch_s: 0.01}
    nozzle: {inner_diameter_mm: 0.41, outer_diameter_mm: 0.72, cone_half_angle_deg: 30.0, cone_height_mm: 5.0}
  - name: T1
    ink: inactive
    offset_mm: [30.0, 0.0, 0.0]
    valve: {kind: mcode, on_command: "M42 P5 S255", off_command: "M42 P5 S0", switch_s: 0.01}
    nozzle: {inner_diameter_mm: 0.41, outer_diameter_mm: 0.72, cone_half_angle_deg: 30.0, cone_height_mm: 5.0}
inks:
  magnetic: {magnetised: true, pressure_psi: 30.0, direction_sign: 1, m_density_kA_m: 70.7}
  inactive: {magnetised: false, pressure_psi: 25.0}
connection:
  kind: simulated
