"""Intelligent connected vehicle: follows the cloud's path, falls back on its own."""
