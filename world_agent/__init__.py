"""The world agent: runs the scenario\x27s world (Eclipse SUMO) and publishes its ground truth."""
