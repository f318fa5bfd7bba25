"""hdt_service.perception.lifter."""
