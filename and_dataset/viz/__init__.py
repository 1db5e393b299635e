"""Pictures a person can look at: contact sheets, bird's-eye views, predictions."""
