"""CogRun modules (filled in by later issues)."""
