"""SQLite persistence of sessions and trials, resume, the single-writer lock, prior library, export."""
