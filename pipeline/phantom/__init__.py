"""The phantom simulator: procedural esophageal and colonic phantoms, a 3-DoF endoscope
driven by the canonical motor commands, a renderer with ground truth, and a scripted
teleoperator. It is the embedded default wherever recordings are needed."""
