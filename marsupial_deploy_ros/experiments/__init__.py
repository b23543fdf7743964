"""The lab: thesis reproduction, benchmarks and instance generators (imports planning, never the reverse)."""
