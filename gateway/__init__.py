"""Gateways between the testbed and other worlds' wires."""
