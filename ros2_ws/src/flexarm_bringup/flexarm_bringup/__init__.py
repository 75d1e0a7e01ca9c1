"""Launch tooling: the graphs, the launcher (`flexarm launch`), the lifecycle client, effective configuration."""
