"""rtctl/control"""
