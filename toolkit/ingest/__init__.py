"""From a real recording to a mouth database: landmarks, head pose, normalised mouth crops."""
