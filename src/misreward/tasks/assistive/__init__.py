"""Feeding and Itch Scratching: look-alikes of assistive-gym's tasks on MuJoCo, built from
primitives in code (``builder``), with the paper's feature layouts (see each module)."""
