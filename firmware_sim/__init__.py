"""Firmware of the ECU and TCU: pure logic, no CAN (never imports python-can or cantools)."""
