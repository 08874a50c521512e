"""Offline replay of CAN logs through the daemon's per-frame path, and playback onto a bus."""
