"""hdt_service.perception."""
