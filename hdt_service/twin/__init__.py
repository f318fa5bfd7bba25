"""hdt_service.twin."""
