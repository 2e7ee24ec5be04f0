"""Command line and orchestration: launch, router, record, sim, and the agents."""
