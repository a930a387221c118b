"""Python oracles of the package's C algorithms (tests only)."""
