"""Rover emulator: ArduPilot-Rover-compatible MAVLink vehicle with physics and a camera.

This package must not import lqd_hil (see README, "Design rules").
"""
