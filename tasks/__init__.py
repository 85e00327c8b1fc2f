"""Task and constraint types: each returns rows (error, Jacobian) that every solver consumes."""
