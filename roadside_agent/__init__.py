"""Roadside unit: senses the scene and publishes ObjectList detections."""
