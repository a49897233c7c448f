// Review mode: send the verdict as JSON to POST /api/reviews, with the page's write token (the
// viewer takes reviews only from its own pages), then load the next arrangement.
"use strict";
(function () {
  const form = document.getElementById("review-form");
  if (!form) return;
  const status = document.getElementById("review-status");
  const token = document.querySelector('meta[name="apor-token"]').content;
  form.addEventListener("submit", async (event) => {
    event.preventDefault();
    const fields = new FormData(form);
    const review = {
      arrangement_id: form.dataset.arrangement,
      reviewer: form.dataset.reviewer,
      verdict: fields.get("verdict"),
      note: fields.get("note") || "",
    };
    status.textContent = "saving…";
    const answer = await fetch("/api/reviews", {
      method: "POST",
      headers: { "Content-Type": "application/json", "X-APOR-Token": token },
      body: JSON.stringify(review),
    });
    if (answer.status === 201) {
      window.location.assign(form.dataset.next);
    } else {
      const problem = await answer.json().catch(() => ({ error: answer.statusText }));
      status.textContent = "not saved: " + problem.error;
      status.className = "error";
    }
  });
})();
