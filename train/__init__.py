"""Scripts a researcher runs: ``python -m train.<script>``."""
