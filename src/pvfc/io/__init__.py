"""Result files and atomic writes."""
