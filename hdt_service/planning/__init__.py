"""hdt_service.planning."""
