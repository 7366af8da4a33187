"""hal/umac"""
