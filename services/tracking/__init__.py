"""The tracker's pure logic: pose, association, fusion, alerts (no bus, no database)."""
