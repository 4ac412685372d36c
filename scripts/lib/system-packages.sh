# Providing Debian packages the careful way, for scripts/bare-metal.sh and scripts/aarch64.sh (sourced):
# apt may only add packages (its plan is printed first, and a plan that removes, upgrades or downgrades
# an installed package is refused), and where it may not, the same packages are downloaded and unpacked
# under target/ instead, where wrappers run them; nothing system-wide changes then.

# apt's plan for installing the packages $@ without recommends (a simulation: it changes nothing).
sp_plan() {
  apt-get -s install --no-install-recommends "$@"
}

# The lines of an apt plan that touch an installed package: a removal, or an "Inst" of a package that is
# installed already (apt writes its installed version in brackets: an upgrade or a downgrade).
sp_plan_changes() {
  grep -E '^(Remv |Inst [^ ]+ \[)' <<<"$1" || true
}

# Installs the packages $@ through apt (as root) after printing apt's plan, which must only add packages.
# Returns 1, saying why, when the plan changes an installed package: the caller then unpacks a copy.
sp_install_adding_only() {
  local plan changes
  plan=$(sp_plan "$@")
  echo "apt's plan (apt-get -s install --no-install-recommends $*):"
  grep -E '^(Inst|Remv) ' <<<"$plan" | sed 's/^/  /'
  changes=$(sp_plan_changes "$plan")
  if [[ -n $changes ]]; then
    echo "refusing to install $* system-wide: apt would change installed packages:"
    sed 's/^/  /' <<<"$changes"
    return 1
  fi
  DEBIAN_FRONTEND=noninteractive apt-get install -y --no-install-recommends --no-remove "$@"
}

# Downloads the packages apt's plan for $2.. would install (`apt-get download`, no root needed) into
# $1/debs and unpacks them under $1/root, after emptying $1 (and making $1/bin for wrappers): no package
# is installed, removed or upgraded.
sp_unpack() {
  local dir=$1 plan list deb
  shift
  plan=$(sp_plan "$@")
  # "Inst name (version ...)", or "Inst name [installed] (version ...)" for an upgrade.
  list=$(awk '/^Inst /{ v = ($3 ~ /^\[/) ? $4 : $3; print $2 "=" substr(v, 2) }' <<<"$plan")
  if [[ -z $list ]]; then
    echo "error: apt's plan for $* installs nothing, so there is nothing to unpack:" >&2
    echo "$plan" >&2
    exit 1
  fi
  echo "downloading into $dir/debs and unpacking into $dir/root (nothing is installed):" $list
  rm -rf "$dir"
  mkdir -p "$dir/debs" "$dir/root" "$dir/bin"
  # shellcheck disable=SC2086  # one word per package
  (cd "$dir/debs" && apt-get download $list)
  for deb in "$dir"/debs/*.deb; do
    dpkg-deb -x "$deb" "$dir/root"
  done
}

# Writes $1/bin/$2: runs $1/root/usr/bin/$2, unpacked by sp_unpack, with the libraries unpacked beside it
# (every directory there that holds a shared object; the host's loader skips those of other machines).
sp_wrapper() {
  local root libs
  root=$(cd "$1/root" && pwd)
  libs=$(find "$root" -name '*.so*' -printf '%h\n' | sort -u | paste -sd:)
  {
    echo '#!/bin/sh'
    echo "# $2 as unpacked under $1 (scripts/lib/system-packages.sh), with the libraries it brought along."
    echo "LD_LIBRARY_PATH=\"$libs\${LD_LIBRARY_PATH:+:\$LD_LIBRARY_PATH}\" exec \"$root/usr/bin/$2\" \"\$@\""
  } >"$1/bin/$2"
  chmod +x "$1/bin/$2"
}
