"""The virtual vehicle: a procedural road with potholes and distractors, rendered into the real wire formats.

`pothole sim render` writes a drive folder (lidar.pcap, gps.nmea, can.log, camera.avi, camera.stamps.csv,
truth.json); `pothole sim play` emits it into the real interfaces. See docs/sim.md.
"""
