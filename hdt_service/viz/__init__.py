"""hdt_service.viz."""
