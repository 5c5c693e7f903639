"""HTML inspection report."""
