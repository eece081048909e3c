"""The console's screens, one module per step of the operator's flow (posting-style: grouped by feature)."""
