"""The graceful-degradation framework (numpy + torch only; runs on any robot's logs)."""
