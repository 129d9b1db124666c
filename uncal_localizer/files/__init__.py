"""Files that stay whole: atomic replacement, and YAML through libyaml where PyYAML has it."""
