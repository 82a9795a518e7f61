#!/usr/bin/env bash
# Builds lcmtypes/java/aquatrack-types.jar so that lcm-spy decodes our messages:
#   lcmtypes/build-jar.sh
#   CLASSPATH=lcmtypes/java/aquatrack-types.jar .venv/bin/lcm-spy --lcm-url "$LCM_DEFAULT_URL"
# Needs a JDK (javac, jar) and the lcm.jar that ships in the lcm wheel.
set -euo pipefail
here=$(cd "$(dirname "$0")" && pwd)
py=${PYTHON:-$here/../.venv/bin/python}
lcm_jar=$("$py" -c 'import lcm, os; print(os.path.join(os.path.dirname(lcm.__file__), "..", "share", "java", "lcm.jar"))')
gen=$(dirname "$py")/lcm-gen
build="$here/java/build"
rm -rf "$build"
mkdir -p "$build/src" "$build/classes"
"$gen" --java --jpath "$build/src" "$here"/*.lcm
javac -nowarn -cp "$lcm_jar" -d "$build/classes" $(find "$build/src" -name '*.java')
jar cf "$here/java/aquatrack-types.jar" -C "$build/classes" .
echo "$here/java/aquatrack-types.jar"
