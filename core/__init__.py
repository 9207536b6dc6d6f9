"""retask core: Event-based STL language, Spot automata, CBF-QP synthesis and online modifications.

core imports neither sim2d nor console.
"""
