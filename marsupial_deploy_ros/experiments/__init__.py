"""Lab side of the package: thesis reproduction, benchmarks and instance generators (imports planning, never imported by it)."""
