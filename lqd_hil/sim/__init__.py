"""Offline closed-loop simulation and Monte Carlo: no sockets, no clocks."""
