"""Tools over recordings and live traffic: record, info, recover, replay, render, export, verify."""
