"""Build-time helpers of the documentation (not part of the packages)."""
