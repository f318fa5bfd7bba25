"""hdt_service.eval."""
