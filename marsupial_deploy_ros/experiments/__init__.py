"""The lab: thesis reproduction, benchmarks, instance generators; imports planning, never imported by it."""
