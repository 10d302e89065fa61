"""Data pipelines: scenes, robots, tasks, planner, rendering, stores and the data stages."""
