"""Experiments at scale: sweep files, missions as Ray tasks, the results table and the figures."""
