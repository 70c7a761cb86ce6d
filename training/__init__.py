"""StenoVLA-3D model, data loading and training stages (issue [6/7])."""
