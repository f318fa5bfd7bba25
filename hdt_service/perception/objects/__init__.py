"""hdt_service.perception.objects."""
