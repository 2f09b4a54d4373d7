; voxfab program 1
; design: golden
; profile: golden-gcode
; profile_sha256: ee2fe3e8f9969d15d58ad68f9e3f4c279856f6101a4830ec7dbe3e4a9bc55447
; dialect: gcode
; tool_version: 0.1.0
; estimated_time_s: 12.500
; body_lines: 62
; content_sha256: 625769ce711d220f42c87f98d6665700a6bd034cbdc4e97c0994b52cb89cd50f
G21
G90
M83
G28
; hand-built golden job
G0 X20 Y20 Z10 F1200
; @ beam=0 layer=0 voxels=0-0 filament=0
G0 Y20.24 Z1.3 F1200
G0 Z0.3 F300
M42 P4 S255
G4 P250
G1 X22 F300
M42 P4 S0
G4 P150
G0 Z1.3 F300
; @ beam=0 layer=0 voxels=1-1 filament=1
G0 X24 F1200
G0 Z0.3 F300
M42 P4 S255
G4 P250
G1 X22 F300
M42 P4 S0
G4 P150
G0 Z1.3 F300
; @ beam=0 layer=0 voxels=0-0 filament=2
G0 X20 Y20.72 F1200
G0 Z0.3 F300
M42 P4 S255
G4 P250
G1 X22 F300
M42 P4 S0
G4 P150
G0 Z1.3 F300
; @ beam=0 layer=0 voxels=1-1 filament=3
G0 X24 F1200
G0 Z0.3 F300
M42 P4 S255
G4 P250
G1 X22 F300
M42 P4 S0
G4 P150
G0 Z1.3 F300
; @
G0 Z10 F300
; tool T0 -> T1
; @ beam=0 layer=1 voxels=0-1 filament=4
G0 X50 Y20.24 Z1.6 F1200
G0 Z0.6 F300
M42 P5 S255
G4 P250
G1 X54 F300
G1 Y20.72 F300
G1 X50 F300
M42 P5 S0
G4 P150
G0 Z1.6 F300
; @
G0 Z10 F300
M42 P4 S0
M42 P5 S0
G0 X30 Y0 Z30 F1200
M84
