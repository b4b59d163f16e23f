"""Where the package's data files (urdf/, config/) are: installed share dir or source tree."""
import os
import sys

PACKAGE = "quad_stability"
SOURCE_ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def _installed_share_dir():
    """The ament share dir of the package, or None when it is not installed."""
    # The PyPI ROS wheels do not set AMENT_PREFIX_PATH; the venv prefix is the install prefix.
    os.environ.setdefault("AMENT_PREFIX_PATH", sys.prefix)
    try:
        from ament_index_python.packages import get_package_share_directory
    except ImportError:
        return None
    try:
        return get_package_share_directory(PACKAGE)
    except Exception:  # PackageNotFoundError, or a broken index
        return None


def _running_from_source_tree():
    return os.path.exists(os.path.join(SOURCE_ROOT, "package.xml"))


def share_path(*parts):
    """Path of share/quad_stability/<parts...>: the source tree's copy when this module
    runs from a checkout (so an edit needs no reinstall), else the installed one."""
    if _running_from_source_tree() and os.path.exists(os.path.join(SOURCE_ROOT, *parts)):
        return os.path.join(SOURCE_ROOT, *parts)
    share_dir = _installed_share_dir()
    if share_dir is not None:
        path = os.path.join(share_dir, *parts)
        if os.path.exists(path):
            return path
    return os.path.join(SOURCE_ROOT, *parts)


def default_urdf_path():
    return share_path("urdf", "quad_stability.urdf")
