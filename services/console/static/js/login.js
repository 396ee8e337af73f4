// Login page: shows the failure note when the server redirected back with ?failed=1.
if (new URLSearchParams(location.search).has("failed")) {
  document.getElementById("login-error").hidden = false;
}
