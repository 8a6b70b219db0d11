"""The kit's runner: executing notebooks, the report and the reference comparison."""
