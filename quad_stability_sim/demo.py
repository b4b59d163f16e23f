"""Placeholder replaced below."""


def main():
    print("demo")
    return 0
