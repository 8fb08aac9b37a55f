"""Human-readable reports generated from manifests (dataset card, evaluation tables)."""
