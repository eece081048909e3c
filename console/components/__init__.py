"""Reusable widgets and modals of the operator console (harlequin-style: one module per component)."""
