"""The I/O shell around the sans-I/O cores: bus, runner, agent main, I/O log."""
