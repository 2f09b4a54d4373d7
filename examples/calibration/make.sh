#!/usr/bin/env bash
# Rebuild the calibration example: the SYNTHETIC measurements, then the fit of them.
# Run from anywhere after `pip install -e .`:  bash examples/calibration/make.sh
set -euo pipefail
cd "$(dirname "$0")"
python make_measurements.py
voxfab calibrate measurements.yaml --fit magnetization,layer_height -o fitted-ink.yaml --plot fit.png
