"""hdt_service.api."""
