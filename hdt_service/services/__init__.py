"""hdt_service.services."""
