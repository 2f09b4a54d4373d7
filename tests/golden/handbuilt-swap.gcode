; voxfab program 1
; design: golden
; profile: golden-swap
; profile_sha256: 1413053eeceec8e1aa00feb88d0625b2ae2e6a4e441f26581d4bbc9c40edce59
; dialect: gcode
; tool_version: 0.1.0
; estimated_time_s: 12.500
; body_lines: 74
; content_sha256: 2c114819e8e87f5dcafcd109a574974d80a7627f9650a606c16d5eb86eff4b38
G21
G90
M83
G28
; hand-built golden job
G0 X20 Y20 Z10 F1200
; @ beam=0 layer=0 voxels=0-0 filament=0
G0 Y20.24 Z1.3 F1200
G0 Z0.3 F300
M400
M42 P6 S255
G4 P250
G1 X22 F300
M400
M42 P6 S0
G4 P150
G0 Z1.3 F300
; @ beam=0 layer=0 voxels=1-1 filament=1
G0 X24 F1200
G0 Z0.3 F300
M400
M42 P6 S255
G4 P250
G1 X22 F300
M400
M42 P6 S0
G4 P150
G0 Z1.3 F300
; @ beam=0 layer=0 voxels=0-0 filament=2
G0 X20 Y20.72 F1200
G0 Z0.3 F300
M400
M42 P6 S255
G4 P250
G1 X22 F300
M400
M42 P6 S0
G4 P150
G0 Z1.3 F300
; @ beam=0 layer=0 voxels=1-1 filament=3
G0 X24 F1200
G0 Z0.3 F300
M400
M42 P6 S255
G4 P250
G1 X22 F300
M400
M42 P6 S0
G4 P150
G0 Z1.3 F300
; @
G0 Z10 F300
; ink T0 inactive
M117 ink T0 inactive
M0 load the inactive ink syringe, then resume
; @ beam=0 layer=1 voxels=0-1 filament=4
G0 X20 Y20.24 Z1.6 F1200
G0 Z0.6 F300
M400
M42 P6 S255
G4 P250
G1 X24 F300
G1 Y20.72 F300
G1 X20 F300
M400
M42 P6 S0
G4 P150
G0 Z1.6 F300
; @
G0 Z10 F300
M400
M42 P6 S0
G0 X0 Y0 Z30 F1200
M84
