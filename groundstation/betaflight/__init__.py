"""Betaflight in the loop: its SITL as a ground-station process, spoken to over MSP (msp.py) and started by sitl.py."""
