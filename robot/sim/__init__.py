"""The digital twin: XPBD cloth, garment library, simulated arm and overhead camera."""
