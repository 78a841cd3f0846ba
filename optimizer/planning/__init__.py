"""Feedrate planning: machine limits, profiles, the toppra baseline, contour
error prediction, the heuristic planner with its retime, the NLP/OCP, and
the results."""
