"""The fusion pipeline as pure logic (no bus, no clock): sweeps, speed, fixes, frames and boxes in; observations out.

See docs/fusion.md. One concern per module: egomotion (odometry), deskew (per-point time), ground (per-sweep
road plane), local_map (rolling accumulation), background (sliding road-plane fits), robust (their median), detect
(regions and candidates), boxes (detector boxes), evidence (JPEG crops), observation (messages), pipeline (the order
of it all: the per-sweep path and the band jobs), backlog (the jobs a detection worker has still to run), intake
(sweeps lost on the way, lag: the real-time counters).
"""
