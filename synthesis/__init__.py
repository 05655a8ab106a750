"""Synthetic 6D-pose datasets: meshes, a NumPy z-buffer rasteriser, scenes and layout writers.

``synthesize.py`` is the command line over this package; see its docstring for the layouts.
"""
