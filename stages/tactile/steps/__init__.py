"""The tactile stage declarations, one module per stage (so each has its own code hash)."""
