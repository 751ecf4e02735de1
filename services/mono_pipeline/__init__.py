"""The camera-only pipeline (pure logic): depth sources, ROIs, wireframe severity, metric measures, tracks."""
