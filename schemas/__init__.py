"""Data contracts of EndoCausal: vocabularies, pydantic records, Arrow schemas, versions."""
