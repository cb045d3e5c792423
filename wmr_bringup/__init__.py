"""Running, recording, analysing and launching the graph."""
