"""bearing-twin."""
