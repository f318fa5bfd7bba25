"""hdt_service.sim."""
