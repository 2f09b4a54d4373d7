# A Marlin 2.x gantry with one pneumatic DIW nozzle. One syringe at a time: the program pauses (M0)
# and the operator swaps the magnetic and inactive ink syringes (ink_swap_s). The valve solenoid is
# on a free pin switched with M42 (the pin must not be a protected one: M42 I allows it if needed).
name: marlin-pneumatic
description: Marlin 2.x gantry, one pneumatic nozzle, manual ink swap, valve on M42 (G-code, serial)
dialect:
  name: gcode
  start: ["G21", "G90", "M83", "G28"]
  end: ["M84"]
  pause: "M0 {message}"
  decimals: 3
motion:
  x: {min_mm: 0.0, max_mm: 220.0, max_speed_mm_s: 150.0, max_accel_mm_s2: 1500.0}
  y: {min_mm: 0.0, max_mm: 220.0, max_speed_mm_s: 150.0, max_accel_mm_s2: 1500.0}
  z: {min_mm: 0.0, max_mm: 200.0, max_speed_mm_s: 8.0, max_accel_mm_s2: 100.0}
  max_accel_mm_s2: 1500.0
  # Marlin's junction deviation cornering (JUNCTION_DEVIATION_MM, default 0.013 mm).
  junction: deviation
  junction_deviation_mm: 0.013
  square_corner_velocity_mm_s: 5.0
  command_overhead_s: 0.0
  # Marlin holds the first move up to ~0.1 s after its queue ran empty (fewer than 3 blocks queued):
  # charged each time motion restarts after a sync (M400, G4, M0). docs/profiles.md has its cost.
  sync_delay_s: 0.1
process:
  filament_width_mm: 0.48
  layer_height_mm: 0.3
  lift_height_mm: 1.0
  print_speed_mm_s: 5.0
  travel_speed_mm_s: 30.0
  z_speed_mm_s: 5.0
  start_dwell_s: 0.3
  stop_dwell_s: 0.2
  lead_in_mm: 0.0
  lead_out_mm: 0.5
  clearance_mm: 0.2
  safe_z_mm: 15.0
  tool_change_s: 0.0
  ink_swap_s: 120.0
  prime_length_mm: 5.0
  plate_origin_mm: [30.0, 30.0]
  beam_spacing_mm: 5.0
  park_mm: [0.0, 200.0, 40.0]
  max_layers: 8
tools:
  - name: T0
    ink: magnetic
    offset_mm: [0.0, 0.0, 0.0]
    # sync_command M400: Marlin answers ok to G0/G1 once they are QUEUED in its planner (16 blocks)
    # and runs M42 the moment it is parsed (Marlin/src/gcode/control/M42.cpp has no
    # planner.synchronize(); MarlinFirmware/Marlin #3214, #11060). Without M400 right before each
    # M42 the valve would open while the nozzle still travels/lowers and close as the print starts.
    valve: {kind: mcode, on_command: "M42 P6 S255", off_command: "M42 P6 S0", switch_s: 0.02, sync_command: "M400"}
    nozzle: {inner_diameter_mm: 0.41, outer_diameter_mm: 0.72, cone_half_angle_deg: 12.0, cone_height_mm: 8.0}
inks:
  magnetic: {magnetised: true, pressure_psi: 30.0, direction_sign: 1, m_density_kA_m: 70.7}
  inactive: {magnetised: false, pressure_psi: 25.0}
connection:
  kind: gcode-serial
  port: /dev/ttyUSB0
  baudrate: 115200
  timeout_s: 5.0
  rx_buffer_bytes: 127
  resend_limit: 10
