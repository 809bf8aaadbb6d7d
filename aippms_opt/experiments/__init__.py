"""aippms_opt.experiments."""
