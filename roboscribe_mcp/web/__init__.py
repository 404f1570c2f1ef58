"""`roboscribe-mcp serve`: the browser view of the standalone loop (plan review, live iterations, video, feedback)."""
