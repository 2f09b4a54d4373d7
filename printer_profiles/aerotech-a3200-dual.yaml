# Aerotech A3200 gantry with two pneumatic DIW heads (the paper's custom Aerotech printer).
# AeroBasic dialect over the A3200 ASCII command interface (TCP port 8000). Each head has a Nordson
# EFD Ultimus V dispenser; the valves are switched by controller digital outputs ($DO[bit].X) so they
# stay in step with motion, and the dispensers' serial ports only set pressures at job start.
name: aerotech-a3200-dual
description: Aerotech A3200 dual-head DIW gantry, two Ultimus V dispensers, valves on $DO (AeroBasic)
dialect:
  name: aerobasic
  # ENABLE/HOME the axes, metric (G71), seconds time base so F is mm/s (G76), absolute (G90).
  start: ["ENABLE X Y Z", "HOME X Y Z", "G71", "G76", "G90"]
  end: ["DISABLE X Y Z"]
  pause: 'MSGPAUSE 0, "{message}"'
  decimals: 4
motion:
  # Linear-motor XY stages (PRO-series class): 300 mm travel, fast and stiff; Z is a ball-screw stage.
  x: {min_mm: 0.0, max_mm: 300.0, max_speed_mm_s: 250.0, max_accel_mm_s2: 2500.0}
  y: {min_mm: 0.0, max_mm: 300.0, max_speed_mm_s: 250.0, max_accel_mm_s2: 2500.0}
  z: {min_mm: 0.0, max_mm: 100.0, max_speed_mm_s: 25.0, max_accel_mm_s2: 500.0}
  max_accel_mm_s2: 2500.0
  # Without VELOCITY ON the A3200 decelerates to rest at the end of every G1 block.
  junction: stop
  junction_deviation_mm: 0.013
  square_corner_velocity_mm_s: 5.0
  # Per-command cost of the ASCII interface round trip and block start (measured order: a few ms).
  command_overhead_s: 0.004
process:
  filament_width_mm: 0.48
  layer_height_mm: 0.3
  lift_height_mm: 1.0
  print_speed_mm_s: 5.0
  travel_speed_mm_s: 40.0
  z_speed_mm_s: 10.0
  start_dwell_s: 0.25
  stop_dwell_s: 0.15
  lead_in_mm: 0.0
  lead_out_mm: 0.5
  clearance_mm: 0.2
  safe_z_mm: 10.0
  tool_change_s: 1.0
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
    valve: {kind: digital_output, output: 0, switch_s: 0.01}
    nozzle: {inner_diameter_mm: 0.41, outer_diameter_mm: 0.72, cone_half_angle_deg: 12.0, cone_height_mm: 8.0}
    dispenser: ultimus0
  - name: T1
    ink: inactive
    # Machine = plate + offset_mm: with T1 active the gantry stands 50 mm further +X to put T1's tip
    # where T0's would be (T1 is mounted 50 mm to -X of T0); both tips touched off at the same height.
    offset_mm: [50.0, 0.0, 0.0]
    valve: {kind: digital_output, output: 1, switch_s: 0.01}
    nozzle: {inner_diameter_mm: 0.41, outer_diameter_mm: 0.72, cone_half_angle_deg: 12.0, cone_height_mm: 8.0}
    dispenser: ultimus1
inks:
  magnetic: {magnetised: true, pressure_psi: 30.0, direction_sign: 1, m_density_kA_m: 70.7}
  inactive: {magnetised: false, pressure_psi: 25.0}
dispensers:
  ultimus0: {kind: ultimus, port: /dev/ttyUSB0, baudrate: 115200, timeout_s: 1.0}
  ultimus1: {kind: ultimus, port: /dev/ttyUSB1, baudrate: 115200, timeout_s: 1.0}
connection:
  kind: aerotech
  port: socket://127.0.0.1:8000
  timeout_s: 5.0
