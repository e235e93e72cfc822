#!/bin/sh
# Prints the path of a Python interpreter of version $1 (3.11, 3.13), or says what to install and fails.
# $PYTHON311 / $PYTHON313 name one on purpose (used or refused, never silently replaced); otherwise tried
# in order: python3.X and python3 on PATH, then pyenv's versions folder (pyenv's shims answer python3.X
# only for the version pyenv has selected).
version="$1"
variable="PYTHON$(echo "$version" | tr -d .)"
override=$(printenv "$variable")
if [ -n "$override" ]; then
    set -- "$override"
else
    pyenv_root=$(pyenv root 2>/dev/null)
    set -- "python$version" python3 $(ls -d "$pyenv_root"/versions/"$version".*/bin/python"$version" 2>/dev/null | sort -V -r)
fi
for candidate in "$@"; do
    found=$("$candidate" -c "import sys; print(sys.executable if sys.version_info[:2] == ($(echo "$version" | tr . ,)) else '')" 2>/dev/null)
    if [ -n "$found" ]; then
        echo "$found"
        exit 0
    fi
done
if [ -n "$override" ]; then
    echo "error: $variable=$override is not a Python $version interpreter." >&2
else
    echo "error: Python $version not found (tried python$version, python3 and pyenv's versions)." >&2
    echo "       Install Python $version (e.g. 'pyenv install $version', or your system's python$version and" >&2
    echo "       python$version-venv packages), or set $variable=/path/to/python$version." >&2
fi
exit 1
