"""Signals shared by every machine: filters (4.19, 4.21, Butterworth, delay, quantisation),
observers (4.32-4.35, 7.5-7.9) and command trajectories (Chs. 4-6, CSV files)."""
